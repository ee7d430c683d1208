"""ROS bags in: a robot's log becomes kpam2 trial files (``kpam2-import``; ``recorders.import_cli``).

A bag (ROS 1 ``.bag``, a ROS 2 bag folder in sqlite3 or mcap storage, or a bare ``.mcap``) is read message by
message in log order, with the types its own definitions give: ROS 2 through rosbags' ``AnyReader``, ROS 1 a
chunk at a time (``recorders.bag_ros1``). The
mapping (``recorders.bag_mapping``) says which topics hold the joints, the wrench, the commands and the
keypoints; ``recorders.bag_streams`` resamples them onto the agent's ticks (gaps are skipped, not guessed);
each tick is then what the simulator's trial loop records (``recorders.mcap_recorder``), computed the same
way: the tool keypoints through the robot's kinematics (Pinocchio, the robot's own URDF), the targets as the
log gives them at the episode's first tick, the nominal frame at the first target (the task's rule), the
virtual sensor at the agent keypoint (the F/T wrench moved there, or eq. (1) on the joint torques), the
command twist (commanded, or derived from the keypoint's motion: the metadata says which), and the state
vector the agent would have seen. Memory stays bounded: the streams keep the samples near the next tick,
an episode one tick (a derived twist needs the next) or the tare window.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.mcap_format import UNLABELED, TrialWriter, part_path
from kpam2_data.nominal import NominalFrame
from kpam2_data.robot import robot_urdf_path
from kpam2_data.state import KeypointObservation
from kpam2_data.tasks import TaskSpec, task_spec
from kpam2_data.wrench import estimate_wrenches_from_joint_torques
from recorders.bag_episodes import Episodes, Outcomes
from recorders.bag_mapping import Mapping
from recorders.bag_robot import ArmKinematics
from recorders.bag_ros1 import Ros1Stream
from recorders.bag_streams import Resampler, StampError
from recorders.bag_topics import STAMPED6, BagError, joint_state_cdr, stamped6_cdr, stream_readers

IMPORT_VERSION = 1
_I3 = np.eye(3)
_I3.flags.writeable = False


@dataclass
class ImportResult:
    bag: Path
    trials: list[Path] = field(default_factory=list)
    ticks: int = 0
    gaps: int = 0
    messages: int = 0


def bag_name(path: Path) -> str:
    """A bag's name: the file's without its suffix, or a ROS 2 bag folder's."""
    for suffix in (".bag", ".mcap", ".db3"):
        if not path.is_dir() and path.name.endswith(suffix):
            return path.name[: -len(suffix)]
    return path.name


class Kinematics:
    """The mapping's robot and the frames the import asks of it: the hand, each tool keypoint fixed to a link,
    the F/T sensor; eq. (1)'s Jacobian at the agent keypoint."""

    def __init__(self, m: Mapping, spec: TaskSpec):
        self.arm = ArmKinematics(robot_urdf_path(m.robot_model, m.urdf), m.joints, m.T_world_base)
        self.hand = self.arm.frame(m.hand_link)
        self.tool = {name: self.arm.frame(s.name, s.T, f"tool.{name}.link") for name, s in m.tool.items() if s.kind == "link"}
        self.sensor = self.arm.frame(m.sensor.name, m.sensor.T, "wrench.sensor.link")
        self.links: dict[str, int] = {}

    def link(self, name: str, key: str) -> int:
        if name not in self.links:
            self.links[name] = self.arm.frame(name, None, key)
        return self.links[name]


#: ticks computed together: the virtual sensor, eq. (1), the state and the derived twist are array maths over
#: a batch (numpy's per-call cost, paid once a batch instead of once a tick); the kinematics stay per tick.
BATCH = 100


class EpisodeWriter:
    """One episode: its ticks computed and written to ``<out>/<name>.mcap`` (``.part`` until finished).

    Each tick's kinematics are taken as it comes (``_row``); the rest is computed and written a batch at a
    time (``_flush``), the last row kept back where a derived twist needs the tick after it."""

    def __init__(self, m: Mapping, spec: TaskSpec, kin: Kinematics, path: Path, meta: dict):
        self.m, self.spec, self.kin, self.path, self.meta = m, spec, kin, path, meta
        self.dt = m.dt_ns / 1e9
        self.t0_ns: int | None = None
        self.writer: TrialWriter | None = None
        self.rows: list[dict] = []  # ticks not yet written: the tare window, a batch, the next for a derived twist
        self.tare = m.tare
        self.ticks = self.gaps = 0
        self.gap_spans: list[list[float]] = []
        self.pending_gaps: list[float] = []
        self.last_t = 0.0
        self.last_twist = np.zeros(6)

    # -- per tick ----------------------------------------------------------------------------------
    def tick(self, tk: int, values: dict | None, phase: str = "") -> None:
        """One resampled tick (None: a gap), and the phase the log gave at it ("": none)."""
        if values is None:
            if self.t0_ns is not None:  # a gap counts once a tick follows it: trailing ones end the episode
                self.pending_gaps.append((tk - self.t0_ns) / 1e9)
            return
        if self.t0_ns is None:
            self.t0_ns = tk
            self._first(values)
        for t_gap in self.pending_gaps:
            self._gap(t_gap)
        self.pending_gaps = []
        t = (tk - self.t0_ns) / 1e9
        self.rows.append({**self._row(values), "t": t, "phase": phase})
        if self.writer is None:
            if self.tare is None and self.m.tare_first_s and t < self.m.tare_first_s:
                return
            self._start()
        if len(self.rows) > BATCH:
            self._flush(final=False)

    def _gap(self, t: float) -> None:
        self.gaps += 1
        if self.gap_spans and t - self.gap_spans[-1][1] <= self.dt * 1.5:
            self.gap_spans[-1][1] = t
        else:
            self.gap_spans.append([t, t])

    def _first(self, values: dict) -> None:
        """At the first tick: the targets as perceived, the nominal frame, the grasps and the static frames."""
        m, spec, kin = self.m, self.spec, self.kin
        targets = {}
        for name, s in m.targets.items():
            pose = s.T if s.kind == "fixed" else _T(values[f"{'tf' if s.kind == 'tf' else 'pose'}:{s.name}"])
            targets[name] = OrientedKeypoint.from_T(name, pose)
        self.nominal = NominalFrame.for_task(targets[spec.target_keypoints[0]], spec.nominal)
        self.T_nominal_world = self.nominal.T_nominal_world
        self.R_nominal_world = self.T_nominal_world[:3, :3]
        targets_nominal = {n: self.nominal.keypoint_to_nominal(kp) for n, kp in targets.items()}
        self.target_state = KeypointObservation(0.0, targets_nominal, np.zeros(6)).pose_vector()  # fixed all episode
        kin.arm.update(values["joints"][:len(m.joints)])
        T_world_hand = kin.arm.T_world(kin.hand)
        tools = self._tools(values)
        self.T_hand_tool = {n: se3.T_inv(T_world_hand) @ T for n, T in tools.items()}
        self.static = [("world", "nominal", self.nominal.T_world_nominal)]
        for n, kp in targets.items():
            self.static += [("world", n, kp.T), ("world", f"{n}_perceived", kp.T)]
        for n, T in self.T_hand_tool.items():
            self.static += [(m.hand_link, n, T), (m.hand_link, f"{n}_perceived", T)]

    def _tools(self, values: dict) -> dict[str, np.ndarray]:
        """The tool keypoints in the world at this tick (the arm at the tick's joints: ``ArmKinematics.update``)."""
        out = {}
        for name, s in self.m.tool.items():
            out[name] = self.kin.arm.T_world(self.kin.tool[name]) if s.kind == "link" else _T(values[f"tf:{s.name}"])
        return out

    def _row(self, values: dict) -> dict:
        """One tick's kinematics (world) and its commands (nominal), from the resampled values."""
        m, spec, kin, nj = self.m, self.spec, self.kin, len(self.m.joints)
        js = values["joints"]
        kin.arm.update(js[:nj])
        T_world_hand = kin.arm.T_world(kin.hand)
        tools = self._tools(values)
        agent = spec.agent_keypoint
        needs_J = agent in kin.tool and (m.external_torque is not None or m.wrench_source == "joint_torque")
        row = {"js": js, "T_world_hand": T_world_hand, "tools": tools, "ext": values.get("ext"),
               "wrench_raw": values.get("wrench"), "J": kin.arm.jacobian_world(kin.tool[agent]) if needs_J else None,
               "T_world_sensor": kin.arm.T_world(kin.sensor) if m.wrench_source == "ft" else None}
        if "twist_cmd" in values:
            row["twist"] = self._commanded_twist(values["twist_cmd"], tools)
        if "wrench_cmd" in values:
            row["wrench_cmd"] = self._to_nominal(values["wrench_cmd"], m.wrench_cmd.frame)
        return row

    def _axes(self, frame: str, key: str) -> np.ndarray:
        if frame == "world":
            return _I3
        if frame == "nominal":
            return self.nominal.T_world_nominal[:3, :3]
        return self.kin.arm.T_world(self.kin.link(frame, key))[:3, :3]

    def _to_nominal(self, v6: np.ndarray, frame: str) -> np.ndarray:
        """A command in ``frame``'s axes (a link's: where ``_row`` put the arm) in nominal axes."""
        return se3.rotate_6(self.R_nominal_world @ self._axes(frame, "action.wrench.frame"), v6)

    def _commanded_twist(self, v6: np.ndarray, tools: dict) -> np.ndarray:
        """A commanded twist moved to the agent keypoint: v_kp = v_point + w x (p_kp - p_point), nominal axes."""
        tw = self.m.twist
        w = se3.rotate_6(self._axes(tw.frame, "action.twist.frame"), v6)
        point = tw.point or self.spec.agent_keypoint
        if point != self.spec.agent_keypoint:
            p_point = tools[point][:3, 3] if point in tools else \
                self.kin.arm.T_world(self.kin.link(point, "action.twist.point"))[:3, 3]
            w = np.concatenate([w[:3] + se3.cross(w[3:], tools[self.spec.agent_keypoint][:3, 3] - p_point), w[3:]])
        return se3.rotate_6(self.R_nominal_world, w)

    # -- writing -----------------------------------------------------------------------------------
    def _start(self) -> None:
        if self.tare is None and self.m.tare_first_s:
            key = "wrench_raw" if self.m.wrench_source == "ft" else "ext"
            self.tare = np.mean([row[key] for row in self.rows], axis=0)
        topics = tuple(t for t in self.spec.extra_topics if t != "/task/truth")
        meta = {**self.meta, "wrench_tare": self.tare,
                "imported": {**self.meta["imported"], "t0_stamp_ns": self.t0_ns}}  # the stamp of t = 0
        self.writer = TrialWriter(self.path, meta, topics, self.spec.progress)
        self.writer.tf(0.0, self.static, topic="/tf_static")

    def _flush(self, final: bool) -> None:
        """Compute and write the rows held: all of them at the end, else all but the last where a derived
        twist needs the tick after it."""
        keep = 0 if final or self.m.twist is not None else 1
        rows = self.rows[:len(self.rows) - keep]
        if not rows:
            return
        self.rows = self.rows[len(rows):]
        m, spec, w, nj = self.m, self.spec, self.writer, len(self.m.joints)
        T_kp = np.stack([r["tools"][spec.agent_keypoint] for r in rows])
        wrench_kp = self._virtual_sensor(rows, T_kp)
        twist = np.stack([r["twist"] for r in rows]) if m.twist is not None else self._derived_twist(rows, T_kp)
        state = self._state_vectors(rows, wrench_kp)
        with_ext = rows[0]["ext"] is not None
        if with_ext and rows[0]["J"] is not None:  # eq. (1) on the untared torques, world axes (as the simulator logs it)
            estimate = estimate_wrenches_from_joint_torques(np.stack([r["J"] for r in rows]), np.stack([r["ext"] for r in rows]))
        for k, r in enumerate(rows):
            t, js = r["t"], r["js"]
            w.joint_state(t, m.joints, js[:nj], js[nj:2 * nj], js[2 * nj:])
            if with_ext:
                w.external_torque(t, m.joints, r["ext"])
                if r["J"] is not None:
                    w.wrench("/wrench_estimate", t, "world", estimate[k])
            if r["wrench_raw"] is not None:
                w.wrench("/wrist_wrench", t, "ft_sensor", r["wrench_raw"])
            w.wrench("/keypoint_wrench", t, "nominal", wrench_kp[k])
            w.twist("/action/keypoint_twist", t, "nominal", twist[k])
            if spec.action == "wrench_twist":
                w.wrench("/action/keypoint_wrench", t, "nominal", r.get("wrench_cmd", wrench_kp[k]))
            w.keypoint_state(t, spec.state_names, state[k])
            w.tf(t, [("world", m.hand_link, r["T_world_hand"])])
            if r["phase"]:
                w.phase(t, r["phase"])  # written where it changes
        self.ticks += len(rows)
        self.last_t = rows[-1]["t"]

    def _state_vectors(self, rows: list[dict], wrench_kp: np.ndarray) -> np.ndarray:
        """``KeypointObservation.state_vector`` per row: the tools (nominal frame: position, then the 6D
        rotation code of ``se3.rot_to_6d``), the targets, the wrench."""
        parts = []
        for name in self.spec.tool_keypoints:
            T = self.T_nominal_world @ np.stack([r["tools"][name] for r in rows])
            parts += [T[:, :3, 3], T[:, :3, 0], T[:, :3, 1]]
        return np.concatenate([*parts, np.broadcast_to(self.target_state, (len(rows), len(self.target_state))), wrench_kp],
                              axis=1)

    def _virtual_sensor(self, rows: list[dict], T_kp: np.ndarray) -> np.ndarray:
        """The contact wrench at the agent keypoint per row, nominal axes: the tared F/T moved there, or eq. (1)."""
        tare = 0.0 if self.tare is None else self.tare
        if self.m.wrench_source == "joint_torque":
            f = estimate_wrenches_from_joint_torques(np.stack([r["J"] for r in rows]),
                                                     np.stack([r["ext"] for r in rows]) - tare)
            return se3.rotate_6s(self.R_nominal_world, f)
        raw = np.stack([r["wrench_raw"] for r in rows]) - tare
        T_kp_sensor = se3.T_invs(T_kp) @ np.stack([r["T_world_sensor"] for r in rows])
        w_kp = se3.transform_wrenches(T_kp_sensor, raw)  # wrench_at_keypoint, expressed in the keypoint frame
        return se3.rotate_6s(self.R_nominal_world @ T_kp[:, :3, :3], w_kp)

    def _derived_twist(self, rows: list[dict], T_kp: np.ndarray) -> np.ndarray:
        """The keypoint's motion to the next tick as the twist that made it, nominal axes (the last tick of the
        episode holds the one before)."""
        following = self.rows[0] if self.rows else None  # the tick after this batch, kept back
        T_next = np.concatenate([T_kp[1:], [following["tools"][self.spec.agent_keypoint]]]) if following else T_kp[1:]
        t = np.array([r["t"] for r in rows] + ([following["t"]] if following else []))
        dt = np.diff(t)[:, None]
        twist = np.zeros((0, 6))
        if len(T_next):
            v = (T_next[:, :3, 3] - T_kp[:len(T_next), :3, 3]) / dt
            w = np.stack([se3.so3_log(Rb @ Ra.T) for Ra, Rb in zip(T_kp[:len(T_next), :3, :3], T_next[:, :3, :3])]) / dt
            twist = se3.rotate_6s(self.R_nominal_world, np.concatenate([v, w], axis=1))
        if len(twist) < len(rows):  # the episode's last tick
            twist = np.concatenate([twist, [twist[-1] if len(twist) else self.last_twist]])
        self.last_twist = twist[-1]
        return twist

    def finish(self, outcome: tuple[bool | None, str, float] | None) -> Path | None:
        """Write what is left and the outcome (None: unlabeled); None where the episode had no tick."""
        if self.t0_ns is None:
            return None
        if self.writer is None:
            self._start()
        self._flush(final=True)
        success, reason, progress = outcome if outcome is not None else (None, UNLABELED, math.nan)
        gaps = {"ticks": self.gaps, "spans_s": self.gap_spans[:20]}
        return self.writer.finish({"success": success, "reason": reason, self.spec.progress: progress,
                                   "duration": self.last_t, "detail": "imported", "import_gaps": gaps})

    def discard(self) -> None:
        """An import that failed: no partial trial file is left."""
        if self.writer is not None:
            self.writer.close()
        part_path(self.path).unlink(missing_ok=True)


def _T(pose7: np.ndarray) -> np.ndarray:
    return se3.T_from_pos_quat(pose7[:3], pose7[3:] / np.linalg.norm(pose7[3:]))


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "episode"


def trial_metadata(m: Mapping, bag: Path, episode: str, index: int, topics: list[str], mapping_file: Path | None) -> dict:
    from kpam2_data import __version__ as version

    return {
        "task": m.task, "category": m.category, "agent": m.agent, "index": index, "hand_frame": m.hand_link,
        "instance": {"instance_id": episode, "category": m.category},
        "robot": {"model": m.robot_model, "urdf": "" if m.robot_model else str(m.urdf), "joints": list(m.joints),
                  "T_world_base": se3.pose_to_dict(m.T_world_base)},
        "imported": {"version": IMPORT_VERSION, "kpam2_version": version, "bag": str(bag), "episode": episode,
                     "topics": topics, "mapping_file": "" if mapping_file is None else str(mapping_file),
                     "mapping": m.raw, "action_source": "commanded" if m.twist is not None else "derived",
                     # wrench-action tasks without a commanded wrench: the measured one is the label
                     "wrench_action_source": "commanded" if m.wrench_cmd is not None else "measured",
                     "wrench_source": m.wrench_source, "time_source": m.time_source, "rate_hz": m.rate_hz,
                     "interpolation": m.interpolation, "max_staleness_s": m.max_staleness_s},
    }


#: the message types a role's topic may have (rosbags' names, ROS 1 and ROS 2 alike).
_TYPES = {"joint_state_topic": ("sensor_msgs/msg/JointState",),
          "wrench.topic": ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench"),
          "action.twist.topic": ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist"),
          "action.wrench.topic": ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench"),
          "targets.pose_topic": ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/Pose"),
          "episodes.split.topic": ("std_msgs/msg/Bool", "std_msgs/msg/String"),
          "phase_topic": ("std_msgs/msg/String",),
          "outcomes.topic": ("std_msgs/msg/Bool", "std_msgs/msg/String")}


def _roles(m: Mapping) -> dict[str, str]:
    """topic -> the mapping key that names it."""
    roles = {m.joint_state_topic: "joint_state_topic"}
    if m.wrench_source == "ft":
        roles[m.wrench_topic] = "wrench.topic"
    if m.external_torque is not None:
        roles[m.external_torque.topic] = "external_torque.topic"
    for key, tf in (("action.twist.topic", m.twist), ("action.wrench.topic", m.wrench_cmd)):
        if tf is not None:
            roles[tf.topic] = key
    roles.update({s.name: "targets.pose_topic" for s in m.targets.values() if s.kind == "pose_topic"})
    if m.split == "topic":
        roles[m.split_topic] = "episodes.split.topic"
    if m.outcome_kind == "topic":
        roles[m.outcome_topic] = "outcomes.topic"
    if m.phase_topic:
        roles[m.phase_topic] = "phase_topic"
    return roles


def _check_topics(bag: Path, topics: dict, m: Mapping) -> None:
    for topic, key in _roles(m).items():
        if topic not in topics:
            raise BagError(f"{bag}: no topic {topic} (the mapping's {key}); the bag has {', '.join(sorted(topics))}")
        msgtype = topics[topic].msgtype
        if key in _TYPES and msgtype not in _TYPES[key]:
            raise BagError(f"{bag}: {topic} is a {msgtype}, the mapping's {key} needs {' or '.join(_TYPES[key])}")
    if any(s.kind == "tf" for s in (*m.tool.values(), *m.targets.values())) and not {"/tf", "/tf_static"} & set(topics):
        raise BagError(f"{bag}: no /tf or /tf_static topic, and the mapping reads keypoints from TF frames")


def _open(bag: Path):
    from rosbags.highlevel import AnyReader

    if not bag.exists():
        raise BagError(f"{bag}: no such bag")
    try:
        if bag.is_file() and bag.suffix == ".bag":  # ROS 1: a chunk at a time (rosbags' reader holds every index)
            return Ros1Stream(bag)
        reader = AnyReader([bag])
        reader.open()
    except Exception as err:  # noqa: BLE001 - rosbags raises its own errors, sqlite3's and OSError
        raise BagError(f"{bag}: cannot read the bag ({_first_line(err)})") from None
    return reader


def _first_line(err: Exception) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text[:200]


class _Import:
    """The state of one bag's import: the open episode and those closed but waiting for their outcome."""

    def __init__(self, bag: Path, m: Mapping, out: Path, mapping_file: Path | None, topics: list[str], start_ns: int,
                 taken: set[Path]):
        self.bag, self.m, self.out, self.mapping_file, self.topics = bag, m, out, mapping_file, topics
        self.spec = task_spec(m.task)
        self.kin = Kinematics(m, self.spec)
        self.episodes = Episodes.for_bag(m, bag_name(bag), start_ns)
        self.outcomes = Outcomes.for_mapping(m)
        self.result = ImportResult(bag)
        self.name: str | None = None
        self.open: tuple[EpisodeWriter, int] | None = None
        self.waiting: list[tuple[EpisodeWriter, str, int]] = []
        self.paths = taken  # the trial files of this run so far: two bags of one name get two files
        self.phases: list[tuple[int, str]] = []  # phase_topic: (ns, text) not yet reached by a tick
        self.phase = ""

    def tick(self, tk: int, values: dict | None) -> None:
        self.result.ticks += values is not None
        self.result.gaps += values is None
        name = self.episodes.at(tk)
        if name != self.name:
            self._close()
            self.name = name
            if name is not None:
                self._finish_waiting(tk)
                self.open = (self._writer(name), tk)
        while self.phases and self.phases[0][0] <= tk:
            self.phase = self.phases.pop(0)[1]
        if self.open is not None:
            self.open[0].tick(tk, values, self.phase)

    def _writer(self, name: str) -> EpisodeWriter:
        m = self.m
        stem = "_".join(_safe(s) for s in (m.task, m.category, m.agent, name))
        path, k = self.out / f"{stem}.mcap", 1
        while path in self.paths:
            path, k = self.out / f"{stem}_{k}.mcap", k + 1
        self.paths.add(path)
        meta = trial_metadata(m, self.bag, name, len(self.result.trials) + len(self.waiting), self.topics,
                              self.mapping_file)
        return EpisodeWriter(m, self.spec, self.kin, path, meta)

    def _close(self) -> None:
        if self.open is not None:
            self.waiting.append((self.open[0], self.name, self.open[1]))
            self.open = None

    def _finish_waiting(self, next_ns: float) -> None:
        for writer, name, start in self.waiting:
            path = writer.finish(self.outcomes.of(name, start, next_ns))
            if path is not None:
                self.result.trials.append(path)
        self.waiting = []

    def finish(self) -> None:
        self._close()
        self._finish_waiting(math.inf)

    def discard(self) -> None:
        for writer in [w for w, _, _ in self.waiting] + ([self.open[0]] if self.open else []):
            writer.discard()


def import_bag(bag: str | Path, m: Mapping, out: Path, mapping_file: Path | None = None,
               progress=None, taken: set[Path] | None = None) -> ImportResult:
    """Import one bag into trial files under ``out``. Raises ``BagError`` or ``MappingError`` (one line);
    an episode being written when that happens leaves no file. ``taken``: trial files already written by
    this run (a name in it gets a suffix), updated."""
    bag = Path(bag)
    reader = _open(bag)
    try:
        _check_topics(bag, reader.topics, m)
        streams, readers = stream_readers(m)
        wanted = set(readers) | set(_roles(m))
        run = _Import(bag, m, out, mapping_file, sorted(wanted & set(reader.topics)), reader.start_time,
                      set() if taken is None else taken)
        out.mkdir(parents=True, exist_ok=True)
        res = Resampler(streams, m.dt_ns, int(round(m.max_staleness_s * 1e9)), m.interpolation == "linear")
        header_time = m.time_source == "header"
        try:
            for topic, ns, msg in _messages(bag, reader, wanted):
                run.result.messages += 1
                if topic == m.split_topic and m.split == "topic":
                    run.episodes.event(ns, msg)
                elif topic == m.outcome_topic and m.outcome_kind == "topic":
                    run.outcomes.event(ns, msg)
                if topic == m.phase_topic and m.phase_topic:
                    run.phases.append((ns, str(msg.data)))
                reads = readers.get(topic)
                if reads is not None:
                    # each sample stamped by its header where it has one and the mapping asks, else the log time
                    for key, sample_ns, value in reads.read(msg):
                        for tk, values in res.push(key, sample_ns if header_time and sample_ns is not None else ns, value):
                            run.tick(tk, values)
                if progress is not None and run.result.messages % 200_000 == 0:
                    progress(run.result.messages, reader.message_count)
            for tk, values in res.flush():
                run.tick(tk, values)
            run.finish()
        except StampError as err:
            run.discard()
            raise BagError(f"{bag}: {err}") from None
        except BaseException:
            run.discard()
            raise
        return run.result
    finally:
        reader.close()


def _messages(bag: Path, reader, wanted: set[str]) -> Iterator[tuple[str, int, object]]:
    """(topic, stamp ns, message) of the wanted topics in log order; the header stamp where the message has
    one is for the streams (``samples``), this ns is the log time. A bag that breaks off is one BagError."""
    connections = [c for c in reader.connections if c.topic in wanted]
    it = reader.messages(connections=connections)
    # the high-rate types of ROS 2 bags straight off their CDR (what rosbags gives, tested against it)
    fast = {c.id: joint_state_cdr if c.msgtype == "sensor_msgs/msg/JointState" else stamped6_cdr
            for c in connections if reader.is2 and c.msgtype in ("sensor_msgs/msg/JointState", *STAMPED6)}
    while True:
        try:
            conn, log_ns, raw = next(it)
            decode = fast.get(conn.id)
            msg = (decode is not None and decode(raw)) or reader.deserialize(raw, conn.msgtype)
        except StopIteration:
            return
        except Exception as err:  # noqa: BLE001 - a truncated or damaged bag, whatever the storage says
            raise BagError(f"{bag}: the bag breaks off or is damaged ({_first_line(err)})") from None
        yield conn.topic, log_ns, msg
