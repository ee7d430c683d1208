"""``kpam2-replay TRIAL.mcap [--out FILE.rrd] [--fps N] [--spawn]``: a trial as a Rerun recording.

On the timeline ``sim_time`` (seconds of the trial): the Panda's collision primitives posed by
Pinocchio forward kinematics of the recorded joint positions, the task's scene as the simulator built
it (``reports.tasks``, chosen by the trial's ``task``: peg-hole's peg and hole fixture, wiping's eraser,
whiteboard and ink, erased as the felt passes), the oriented keypoint frames of the task's spec (true
and perceived) and the nominal frame as axes, the keypoint wrench's force as an arrow at the agent
keypoint, and as time series the keypoint force and torque (nominal axes) and the task's own; the
agent's phase as a text log. The 3D scene is logged at ``--fps`` (display rate), the time series at the
recorded rate.

Entity paths (``entities(task)``; ``ENTITIES`` is peg-hole's): ``world/robot/<link>`` (a Transform3D per
frame) with its primitives logged once as static geometry under ``world/robot/<link>/collision/...``;
``world/nominal``, per target keypoint ``world/<kp>`` and ``world/<kp>_perceived``, per tool keypoint
``world/robot/panda_hand/<kp>`` and ``..._perceived`` (static); ``world/keypoint_force``;
``plots/force``, ``plots/torque``; ``phase``; ``trial`` (a summary). Peg-hole adds
``world/robot/panda_hand/p_peg_end/peg``, ``world/p_hole_top/fixture`` and ``plots/insertion_depth``;
wiping adds ``world/p_board_edge/board``, ``world/p_board_edge/ink`` (logged when cells get erased),
``world/robot/panda_hand/p_center/eraser``, ``plots/normal_force`` (true, and the commanded fz),
``plots/front_edge_offset`` and ``plots/erased_fraction``.

A pick trial (``trial.pick``) starts before t = 0 with its pick and carry: the robot and its fingers as
recorded on /pick/joint_states, the object (``ReportTask.object_solids``) at its true pose from /pick/tf
under ``world/pick_object``, cleared at t = 0, where the closed loop's own drawing of it takes over (the
scene's solids held in the hand appear only then). A pick that failed (no closed loop) replays alone, up to
its outcome at t = 0.

An imported trial (``kpam2-import``: its metadata's ``imported``) has no object geometry: the robot is its
own URDF (the metadata's ``robot``; its hand link instead of ``panda_hand`` in the paths), with the keypoint
frames, the wrench and the series that need no geometry.

A file cut short (killed recorder) replays up to its last whole chunk. Reads trials only through
``kpam2_data.trial_arrays.load_trial``.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
from tqdm import tqdm

from kpam2_data import se3
from kpam2_data.mcap_format import TrialFileError, trial_stem
from kpam2_data.robot import robot_urdf_path
from kpam2_data.tasks import LEGACY_TASK, TaskError, task_of
from kpam2_data.trial_arrays import TrialArrays, load_trial
from reports.robot_model import PandaModel, Primitive, frame_poses, load_panda, load_urdf_robot
from reports.tasks import ReportTask, Solids, fitted_frames, keypoint_frames, report_task

TIMELINE = "sim_time"
FORCE_ARROW_M_PER_N = 0.005  # 10 N draws as 5 cm
AXIS_LENGTH = 0.04  # m
ROBOT_COLOR = (170, 170, 180)
FORCE_COLOR = (240, 200, 0)
CLOUD_PATH = "world/camera_points"  # the depth camera's capture, in trials that have one
CLOUD_COLOR = (90, 200, 120)
CLOUD_RADIUS = 0.0006  # m, half the pixel footprint at the camera's distance
GENERIC_ENTITIES = ("world/keypoint_force", "plots/force", "plots/torque", "phase", "trial")
PICK_OBJECT_PATH = "world/pick_object"
HAND_PATH = "world/robot/panda_hand/"


def entities(task: str) -> tuple[str, ...]:
    """The entity paths of a replay of ``task``, besides the robot's links."""
    parts = report_task(task)
    return (*keypoint_frames(parts.spec), *parts.scene_paths, *parts.series_paths, *GENERIC_ENTITIES)


ENTITIES = entities(LEGACY_TASK)


class ReplayError(Exception):
    """The recording cannot be written; ``str()`` is a one-line message."""


@dataclass
class Replay:
    output: Path
    frames: int  # 3D frames logged
    samples: int  # time-series samples logged
    duration: float  # s of sim time covered


def default_output(trial_path: Path) -> Path:
    """``<trial>.rrd`` beside the trial file, or in the working directory where that folder is read-only."""
    folder = trial_path.parent if os.access(trial_path.parent, os.W_OK) else Path.cwd()
    return folder / f"{trial_stem(trial_path.name)}.rrd"


def display_frames(t: np.ndarray, fps: float) -> np.ndarray:
    """Indices of the samples shown at ``fps``: the first sample at or after each display tick, and the last."""
    ticks = np.arange(t[0], t[-1], 1.0 / fps)
    idx = np.unique(np.append(np.searchsorted(t, ticks - 1e-9), len(t) - 1))
    return idx[idx < len(t)]


def _transform(T: np.ndarray) -> rr.Transform3D:
    return rr.Transform3D(translation=T[:3, 3], quaternion=se3.rot_to_quat(T[:3, :3]))


def _log_primitives(rec: rr.RecordingStream, path: str, primitives: list[Primitive]) -> None:
    by_kind: dict[str, list[Primitive]] = {}
    for p in primitives:
        by_kind.setdefault(p.kind, []).append(p)
    for kind, prims in by_kind.items():
        radii = [p.size[0] for p in prims]
        lengths = [2 * p.size[-1] for p in prims]
        centers = [p.T_link_shape[:3, 3] for p in prims]
        style = {"quaternions": [se3.rot_to_quat(p.T_link_shape[:3, :3]) for p in prims],
                 "colors": [ROBOT_COLOR] * len(prims), "fill_mode": "solid"}
        if kind == "box":
            shape = rr.Boxes3D(half_sizes=[p.size for p in prims], centers=centers, **style)
        elif kind == "sphere":
            shape = rr.Ellipsoids3D(radii=radii, centers=centers, **style)
        elif kind == "cylinder":
            shape = rr.Cylinders3D(radii=radii, lengths=lengths, centers=centers, **style)
        else:  # capsule: Rerun's runs from its translation along +z
            starts = [p.T_link_shape[:3, 3] - p.T_link_shape[:3, 2] * p.size[1] for p in prims]
            shape = rr.Capsules3D(radii=radii, lengths=lengths, translations=starts, **style)
        rec.log(f"{path}/collision/{kind}s", shape, static=True)


def _log_meshes(rec: rr.RecordingStream, path: str, meshes) -> None:
    for k, (file, T, scale) in enumerate(meshes):
        rec.log(f"{path}/collision/mesh{k}", rr.Asset3D(path=file), rr.Transform3D(
            translation=T[:3, 3], quaternion=se3.rot_to_quat(T[:3, :3]), scale=scale), static=True)


def imported(trial: TrialArrays) -> bool:
    """A trial made from a robot's log (``kpam2-import``): no object geometry, its own robot."""
    return "imported" in trial.info.trial


def robot_of(trial: TrialArrays) -> tuple[PandaModel, np.ndarray]:
    """The robot a trial's joints drive and T_world_base: the simulator's Panda, or an imported robot's URDF."""
    robot = (trial.info.trial.get("robot") if imported(trial) else None) or {}
    T_world_base = se3.pose_from_dict(robot["T_world_base"]) if robot.get("T_world_base") else np.eye(4)
    if not robot or robot.get("model") == "panda":
        return load_panda(dressed=trial.pick is not None), T_world_base
    try:
        model = load_urdf_robot(robot_urdf_path(robot.get("model", ""), robot.get("urdf", "")), tuple(robot["joints"]),
                                trial.hand_frame)
    except Exception as err:  # noqa: BLE001 - a URDF gone or changed since the import
        raise ReplayError(f"{trial.info.path}: the robot's URDF does not load: {' '.join(str(err).split())[:200]}") from None
    return model, T_world_base


def _solids(s: Solids):
    quats = [se3.rot_to_quat(T[:3, :3]) for T in s.poses]
    centers = s.poses[:, :3, 3]
    if s.kind == "box":
        return rr.Boxes3D(half_sizes=s.sizes / 2, centers=centers, quaternions=quats, colors=s.colors,
                          fill_mode="solid")
    return rr.Cylinders3D(radii=s.sizes[:, 0], lengths=s.sizes[:, 1], centers=centers, quaternions=quats,
                          colors=s.colors, fill_mode="solid")


def _log_static_scene(rec: rr.RecordingStream, trial: TrialArrays, panda: PandaModel, parts: ReportTask) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for link in panda.links:
        _log_primitives(rec, f"world/robot/{link}", panda.primitives.get(link, []))
        _log_meshes(rec, f"world/robot/{link}", panda.meshes.get(link, []))
    held = len(trial) > 0  # a pick that failed holds nothing: no frame or solid in the hand
    for path, (parent, child) in keypoint_frames(parts.spec, trial.hand_frame).items():
        if held or parent != trial.hand_frame:
            rec.log(path, _transform(trial.static(parent, child)), rr.TransformAxes3D(AXIS_LENGTH, show_frame=True),
                    static=True)
    for path, (parent, child) in fitted_frames(parts.spec, trial.static_frames).items():
        rec.log(path, _transform(trial.static(parent, child)), rr.TransformAxes3D(AXIS_LENGTH, show_frame=True),
                static=True)
    for path, solids in ({} if imported(trial) else parts.scene(trial)).items():
        if trial.pick is not None and path.startswith(HAND_PATH):  # not in the hand before the pick
            if held:
                rec.set_time(TIMELINE, duration=0.0)
                rec.log(path, _solids(solids))
        else:
            rec.log(path, _solids(solids), static=True)
    if trial.cloud is not None:
        rec.log(CLOUD_PATH, rr.Points3D(trial.cloud, colors=CLOUD_COLOR, radii=CLOUD_RADIUS), static=True)
    rec.log("trial", rr.TextDocument(_summary_markdown(trial, parts), media_type=rr.MediaType.MARKDOWN), static=True)


def _summary_markdown(trial: TrialArrays, parts: ReportTask) -> str:
    info = trial.info
    meta, outcome = info.trial, info.outcome or {}
    instance = meta.get("instance", {})
    lines = [
        f"# {info.path.name}",
        f"- status: **{info.status}**" + (f" ({outcome.get('reason')})" if outcome.get("reason") else ""),
        f"- task: {parts.name}, agent: {meta.get('agent')}, category: {meta.get('category')}, "
        f"instance: {instance.get('instance_id')} ({instance.get('split')})",
        _replayed_line(trial),
        *(_imported_lines(trial) if imported(trial) else parts.summary_lines(trial)),
    ]
    return "\n".join(lines) + "\n"


def _imported_lines(trial: TrialArrays) -> list[str]:
    source = trial.info.trial["imported"]
    return [f"- imported from {source.get('bag')} (episode {source.get('episode')}), action "
            f"{source.get('action_source')}, wrench from {source.get('wrench_source')}; no object geometry"]


def _replayed_line(trial: TrialArrays) -> str:
    if not len(trial):
        return "- replayed: the pick alone (it ended the trial before the closed loop)"
    line = f"- replayed: {len(trial)} ticks, t = {trial.t[0]:.2f} .. {trial.t[-1]:.2f} s"
    if trial.pick is not None:
        line += f", after the pick and the carry from t = {trial.pick.t[0]:.2f} s"
    return line


def _log_time_series(rec: rr.RecordingStream, trial: TrialArrays, parts: ReportTask) -> None:
    times = [rr.TimeColumn(TIMELINE, duration=trial.t)]
    series = {
        "plots/force": (trial.wrench_keypoint[:, :3], ["fx", "fy", "fz"]),
        "plots/torque": (trial.wrench_keypoint[:, 3:], ["tx", "ty", "tz"]),
        **_task_series(trial, parts),
    }
    for path, (values, names) in series.items():
        rec.log(path, rr.SeriesLines(names=names), static=True)
        rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=values))


def _task_series(trial: TrialArrays, parts: ReportTask) -> dict:
    """The task's own time series; an imported trial has those that need no ground truth or geometry."""
    try:
        return parts.series(trial)
    except (TrialFileError, KeyError, TypeError, ValueError):
        if not imported(trial):
            raise
        return {}


def _log_phases(rec: rr.RecordingStream, trial: TrialArrays) -> None:
    t_last = trial.t[-1] if len(trial) else 0.0  # a pick that failed: its outcome at t = 0
    for t, phase, detail in trial.phases:
        if t > t_last:
            break  # past the replayed ticks (a truncated file)
        rec.set_time(TIMELINE, duration=t)
        rec.log("phase", rr.TextLog(f"{phase}: {detail}" if detail else phase, level=rr.TextLogLevel.INFO))
    if trial.info.outcome is not None:
        out = trial.info.outcome
        rec.set_time(TIMELINE, duration=t_last)
        level = rr.TextLogLevel.INFO if out.get("success") else rr.TextLogLevel.WARN
        rec.log("phase", rr.TextLog(f"outcome: {'success' if out.get('success') else out.get('reason')} "
                                    f"{out.get('detail', '')}".rstrip(), level=level))


def _report_parts(trial: TrialArrays) -> ReportTask:
    try:
        return report_task(task_of(trial.info.trial))
    except TaskError as err:
        raise TrialFileError(f"{trial.info.path}: {err}") from None


def _log_pick(rec: rr.RecordingStream, trial: TrialArrays, panda: PandaModel, parts: ReportTask, fps: float) -> int:
    """The pick and the carry before t = 0: the robot, its fingers and the object; returns the frames logged."""
    pick = trial.pick
    frames = display_frames(pick.t, fps)
    links = frame_poses(panda, pick.q[frames], panda.links, pick.fingers[frames])
    rec.set_time(TIMELINE, duration=pick.t[0])
    rec.log("phase", rr.TextLog("pick and carry", level=rr.TextLogLevel.INFO))
    for name, solids in parts.object_solids(trial).items():
        rec.log(f"{PICK_OBJECT_PATH}/{name}", _solids(solids))
    for k, i in enumerate(frames):
        rec.set_time(TIMELINE, duration=pick.t[i])
        for link in panda.links:
            rec.log(f"world/robot/{link}", _transform(links[link][k]))
        rec.log(PICK_OBJECT_PATH, _transform(pick.T_world_object[i]))
    if len(trial):  # the closed loop draws it from t = 0; a pick that failed leaves it where it ended
        rec.set_time(TIMELINE, duration=0.0)
        rec.log(PICK_OBJECT_PATH, rr.Clear(recursive=True))
    return len(frames)


def log_trial(rec: rr.RecordingStream, trial: TrialArrays, fps: float = 30.0, progress: bool = True) -> Replay:
    """Log one trial into ``rec`` (any sink). Returns what was logged."""
    parts = _report_parts(trial)
    panda, T_world_base = robot_of(trial)
    _log_static_scene(rec, trial, panda, parts)
    pick_frames = _log_pick(rec, trial, panda, parts, fps) if trial.pick is not None else 0
    _log_phases(rec, trial)
    if not len(trial):  # the pick alone
        return Replay(output=Path(), frames=pick_frames, samples=0, duration=float(-trial.pick.t[0]))
    _log_time_series(rec, trial, parts)

    frames = display_frames(trial.t, fps)
    # the fingers as recorded per tick (/gripper/joint_states), else where a pick closed them, else the grasp's
    fingers = trial.fingers[frames] if trial.fingers is not None else (trial.info.trial.get("pick") or {}).get("finger_positions")
    links = {k: T_world_base @ v for k, v in frame_poses(panda, trial.q[frames], panda.links, fingers).items()}
    T_world_tip = trial.tool_in_world(parts.spec.agent_keypoint)[frames]
    R_world_nominal = trial.static("world", "nominal")[:3, :3]
    force_world = trial.wrench_keypoint[frames, :3] @ R_world_nominal.T
    updates = iter(()) if imported(trial) else parts.scene_updates(trial, frames)
    update = next(updates, None)
    for k, i in enumerate(tqdm(frames, desc=f"replay {trial.info.path.name}", unit="frame", disable=not progress)):
        rec.set_time(TIMELINE, duration=trial.t[i])
        for link in panda.links:
            rec.log(f"world/robot/{link}", _transform(links[link][k]))
        rec.log("world/keypoint_force", rr.Arrows3D(
            origins=[T_world_tip[k, :3, 3]], vectors=[force_world[k] * FORCE_ARROW_M_PER_N], colors=FORCE_COLOR,
            labels=[f"{np.linalg.norm(force_world[k]):.1f} N"]))
        while update is not None and update[0] <= i:
            for path, solids in update[1].items():
                rec.log(path, _solids(solids))
            update = next(updates, None)
    t_first = trial.pick.t[0] if trial.pick is not None else trial.t[0]
    return Replay(output=Path(), frames=pick_frames + len(frames), samples=len(trial), duration=float(trial.t[-1] - t_first))


def replay_trial(path: str | os.PathLike, out: str | os.PathLike | None = None, *, fps: float = 30.0,
                 spawn: bool = False, progress: bool = True) -> Replay:
    """Write the Rerun recording of a trial file to ``out`` (default ``default_output(path)``); with
    ``spawn`` also stream it to a Rerun viewer started for it. Raises ``TrialFileError`` for a bad file."""
    trial = load_trial(path, pick_only=True)
    _report_parts(trial)  # a task without a replay is refused before any file is written
    out = Path(out) if out is not None else default_output(Path(path))
    if not out.parent.is_dir():
        raise ReplayError(f"{out}: output folder {out.parent} does not exist")
    rec = rr.RecordingStream("kpam2_replay", recording_id=trial.info.path.name)
    try:
        if spawn:
            rr.spawn(connect=False)
            rec.set_sinks(rr.FileSink(str(out)), rr.GrpcSink())
        else:
            rec.save(out)
    except RuntimeError as err:  # what rerun raises for a file it cannot create
        raise ReplayError(f"{out}: cannot write the recording: {str(err).splitlines()[0]}") from None
    result = log_trial(rec, trial, fps=fps, progress=progress)
    try:
        rec.flush()
    except RuntimeError as err:  # the viewer went away: the file sink has the recording all the same
        print(f"kpam2-replay: viewer: {str(err).splitlines()[0]}", file=sys.stderr)
    rec.disconnect()
    result.output = out
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kpam2-replay", description="Replay a kpam2 trial file as a Rerun recording (.rrd).")
    parser.add_argument("trial", type=Path, help="trial file (.mcap, or a .mcap.part cut short)")
    parser.add_argument("--out", type=Path, help="output .rrd (default: <trial>.rrd beside it, else in the working directory)")
    parser.add_argument("--fps", type=float, default=30.0, help="display rate of the 3D scene (default 30)")
    parser.add_argument("--spawn", action="store_true", help="also open the Rerun viewer on it")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if not args.fps > 0:
        parser.error("--fps must be positive")
    try:
        r = replay_trial(args.trial, args.out, fps=args.fps, spawn=args.spawn, progress=not args.quiet)
    except (TrialFileError, ReplayError) as err:
        print(f"kpam2-replay: {err}", file=sys.stderr)
        return 2
    size = r.output.stat().st_size if r.output.exists() else 0
    print(f"kpam2-replay: {args.trial} -> {r.output} ({size / 1e6:.1f} MB): {r.frames} frames at {args.fps:g} fps, "
          f"{r.samples} samples, {r.duration:.2f} s of sim time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
