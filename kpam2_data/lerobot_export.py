"""``kpam2-export``: successful trials -> a LeRobotDataset (v3), written through LeRobot's own API.

    kpam2-export runs/a --out datasets/kpam2_pegs --repo-id local/kpam2_pegs --fps 50 --agent kpam2 --split train

A dataset holds the trials of one task (``--task``; by default the one task of the selected trials, and
a selection of several is refused). Each successful trial is one episode. Its keypoint-frame state and
action are resampled onto the fps grid of the trial's sim clock (frame k at t = k / fps) by taking the
last agent tick at or before each grid time: the state the agent had seen by then and the action it was
commanding (a zero-order hold, exactly what the robot executed). Features, all float32, every dimension
named from the task's spec (``kpam2_data.tasks``):

- ``observation.state``: the task's oriented keypoints in the nominal frame (position, m, and the first
  two columns of the rotation matrix), ``spec.pose_names`` (peg-hole: ``p_peg_end``, ``p_hole_top``);
- ``observation.environment_state``: the virtual-sensor wrench at the agent keypoint (N, N m), nominal axes,
  then the history, clock and contact features of ``--history`` / ``--elapsed`` / ``--contacts``
  (``kpam2_data.imitation_features``,
  the same code the learned agent runs; the config is ``meta/kpam2_features.json``);
- ``action``: ``spec.learned_action_names``: the commanded twist of the agent keypoint (m/s, rad/s), then
  for wrench-action tasks (wiping) the commanded keypoint wrench (N, N m), nominal axes, and for tasks
  that let their object go (place) ``release``: 0 while the agent acts, 1 from the tick it said it was
  done (the frames of the runner's release and retreat follow, so a policy learns when to let go). With
  ``--admittance K`` the linear twist is given as the force target of an admittance law (N; ``force_target.fx``
  ...), which the learned agent runs (``kpam2_data.imitation_features``).

The label is the agent's own command, or where a trial ran another agent in shadow (``kpam2-record
--shadow``, dataset aggregation) the shadow's (``/shadow/keypoint_twist``). ``--labeler NAME`` selects the
trials NAME labelled: those it drove and succeeded in (perturbed ones included: their logged command is
the clean one) and those it shadowed, whatever their outcome (the shadow's label of a state is good
whether the driver went on to fail or not); incomplete and damaged files never. ``--shadow-horizon S`` ends
such an episode where the driver has not followed its shadow for S seconds (``shadow_parting``): a shadow
that follows the robot (kpam2's ``follow``) keeps its own phase, which waits on a motion the driver never
makes, and from there on its labels stand for that phase, not for the driver's states.

The episode's task text is the spec's ``instruction``. Provenance of every episode (source file,
instance, split, seed, trial index, category, agent, perception error) is ``meta/kpam2_episodes.parquet``
beside LeRobot's own metadata; ``read_provenance(root)`` loads it. Failed and incomplete trials are
never exported.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from kpam2_data.imitation_features import (FeatureConfig, env_names, episode_features, filtered_forces,
                                           force_targets, learned_action_names, phase_one_hot, read_feature_config,
                                           write_feature_config)
from kpam2_data.lerobot_env import offline_quiet_lerobot
from kpam2_data.mcap_format import TrialFileError, TrialInfo, find_trial_files, read_messages, read_trial_info
from kpam2_data.tasks import LEGACY_TASK, RELEASE_PHASES, TaskError, TaskSpec, task_of, task_spec
from kpam2_data.trial_arrays import load_vectors

EXIT_USAGE = 2
PROVENANCE_FILE = "meta/kpam2_episodes.parquet"
STATE_KEY, ENV_KEY, ACTION_KEY = "observation.state", "observation.environment_state", "action"


class ExportError(Exception):
    """One-line reason why the export cannot go on."""


class GapError(ExportError):
    """A trial whose agent ticks have a gap (an imported log whose topics dropped out for longer than the
    import's ``max_staleness_s``): a dataset's frames are never bridged over it, so it is not exported."""


def features(spec: TaskSpec | None = None, config: FeatureConfig = FeatureConfig()) -> dict:
    spec = spec or task_spec(LEGACY_TASK)

    def vector(names):
        return {"dtype": "float32", "shape": (len(names),), "names": list(names)}

    return {STATE_KEY: vector(spec.pose_names), ENV_KEY: vector(env_names(config)),
            ACTION_KEY: vector(learned_action_names(spec.learned_action_names, config))}


def labeler_of(trial: dict) -> str | None:
    """Whose commands label a trial: its shadow agent's, else its own agent's."""
    return (trial.get("shadow") or {}).get("agent") or trial.get("agent")


def task_text(trial: dict) -> str:
    return task_spec(task_of(trial)).instruction.format(category=trial.get("category", "?"))


def trial_files(runs: list[str]) -> list[Path]:
    """Finished trial files (``*.mcap``) under the runs, in the order given."""
    for run in runs:
        if not Path(run).exists():
            raise ExportError(f"{run}: no such file or folder")
    return find_trial_files(runs, suffixes=(".mcap",))


@dataclass
class Selected:
    infos: list[TrialInfo]
    skipped: dict[str, int]  # why a file was not taken -> count
    damaged: list[str] = field(default_factory=list)  # "path: reason" of each unreadable or damaged file

    def skip(self, why: str, damage: str | None = None) -> None:
        """Count one file not taken, and say what was wrong with it if it is damaged."""
        self.skipped[why] = self.skipped.get(why, 0) + 1
        if damage is not None:
            self.damaged.append(damage)


def select_trials(files: list[Path], task=None, category=None, agent=None, split=None, labeler=None) -> Selected:
    """The trials that pass the filters, from metadata only: successful ones, and with ``labeler`` also the
    finished trials that agent shadowed."""
    selected = Selected([], {})
    skip = selected.skip
    for f in files:
        try:
            info = read_trial_info(f)
        except TrialFileError as err:
            skip("unreadable", str(err))
            continue
        t = info.trial
        shadowed = bool(t.get("shadow")) and info.status != "incomplete"
        if info.status != "success" and not (labeler and shadowed):
            skip(info.status)
        elif labeler and labeler_of(t) != labeler:
            skip("filtered out")
        elif (task and task_of(t) != task) or (category and t.get("category") != category) \
                or (agent and t.get("agent") != agent):
            skip("filtered out")
        elif split and (t.get("instance") or {}).get("split") != split:
            skip("filtered out")
        else:
            selected.infos.append(info)
    return selected


def resample(t: np.ndarray, values: np.ndarray, fps: float, path) -> np.ndarray:
    """Zero-order hold of per-tick ``values`` onto the grid k / fps, k = 0 .. floor(t_end * fps).
    Refuses a clock that does not start at 0, is not strictly increasing, has gaps, or ticks slower
    than the requested fps (that would repeat samples, not resample)."""
    if len(t) < 2:
        raise ExportError(f"{path}: cannot resample: only {len(t)} agent tick(s)")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ExportError(f"{path}: cannot resample: timestamps not strictly increasing")
    tick = float(np.median(dt))
    if abs(t[0]) > 0.5 * tick:
        raise ExportError(f"{path}: cannot resample: the agent clock starts at {t[0]:.3f} s, not 0")
    if np.max(dt) > 1.5 * tick:
        raise GapError(f"{path}: cannot resample: a {np.max(dt) * 1000:.0f} ms gap in the agent ticks")
    if fps * tick > 1.0 + 1e-6:
        raise ExportError(f"{path}: cannot resample at {fps:g} fps: recorded at {1 / tick:.0f} Hz")
    grid = np.arange(int(np.floor(t[-1] * fps + 1e-6)) + 1) / fps
    idx = np.searchsorted(t, grid + 1e-9, side="right") - 1
    return values[idx]


def label_topics(trial: dict, spec: TaskSpec) -> tuple[str, ...]:
    """The topics of a trial's action labels: its shadow's commands where it had one, else its own."""
    prefix = "/shadow" if trial.get("shadow") else "/action"
    return (f"{prefix}/keypoint_twist",) + ((f"{prefix}/keypoint_wrench",) if spec.action == "wrench_twist" else ())


def label_phase_topic(trial: dict) -> str:
    """The phase log of a trial's labelling agent: its shadow's where it had one, else its own."""
    return "/shadow/phase" if trial.get("shadow") else "/agent/phase"


def phase_name(logged: str) -> str:
    """The phase of a logged phase: a learned agent logs ``<policy>:<phase>``, its mode."""
    return logged.split(":", 1)[-1]


def frame_phases(path: Path, topic: str, n_frames: int, fps: float) -> list[str]:
    """A phase log's phase at each frame of the grid."""
    changes = [(t, phase_name(msg.phase)) for _, t, msg in read_messages(path, [topic])]
    if not changes:
        raise ExportError(f"{path}: no {topic} messages to label the phases with")
    times = np.array([t for t, _ in changes])
    idx = np.searchsorted(times, np.arange(n_frames) / fps + 1e-9, side="right") - 1
    return [changes[max(i, 0)][1] for i in idx]


def episode_frames(path: Path, fps: float, spec: TaskSpec | None = None,
                   config: FeatureConfig = FeatureConfig(), shadow_horizon: float = 0.0) -> tuple[dict, TrialInfo]:
    spec = spec or task_spec(LEGACY_TASK)
    # Only the topics the dataset holds, decoded in bulk (``load_vectors``).
    trial = read_trial_info(path).trial
    labels = label_topics(trial, spec)
    topics = ("/agent/state",) + labels
    cut = shadow_horizon > 0 and bool(trial.get("shadow"))
    driver = ("/action/keypoint_twist",) if cut else ()  # after the labels: the driver's own twist, to cut by
    info, t, values, state_names = load_vectors(path, topics + driver)
    if state_names != list(spec.state_names):
        raise ExportError(f"{path}: /agent/state names differ from this version's {spec.name} layout")
    if any(v is None for v in values.values()):
        raise ExportError(f"{path}: a {spec.name} trial without {', '.join(labels)}")
    both = resample(t, np.hstack([values[k] for k in topics + driver]), fps, path)
    n_pose, n_state = len(spec.pose_names), len(spec.state_names)
    n_label = n_state + sum(values[k].shape[1] for k in labels)
    grid = np.arange(len(both)) / fps
    # A learned mode: the label is the labelling agent's phase; the memory in the observation is what the
    # driver itself had (its own predictions, for a learned agent run with a shadow). The driver's phases
    # also say when it was done (release tasks); without a shadow they are the labels, read once.
    labelled = driven = None
    if config.phases:
        labelled = frame_phases(path, label_phase_topic(trial), len(grid), fps)
    if config.phases or spec.releases:
        driven = labelled if labelled is not None and not trial.get("shadow") else \
            frame_phases(path, "/agent/phase", len(grid), fps)
    memory = driven if config.phases else None
    state, env = episode_features(grid, both[:, :n_pose], both[:, n_pose:n_state], config, fps, memory)
    action = both[:, n_state:n_label].astype(np.float32)
    if config.admittance:  # the linear twist as the force target of the learned agent's admittance law
        action[:, :3] = force_targets(action[:, :3], filtered_forces(env[:, :3], fps), config.admittance)
    if spec.releases:  # 1 from the tick the agent said it was done: the runner's phases follow
        done = np.isin(driven, RELEASE_PHASES)
        action = np.hstack([action, done.astype(np.float32)[:, None]])
    if labelled is not None:
        action = np.hstack([action, phase_one_hot(config, labelled)])
    frames = {STATE_KEY: state, ENV_KEY: env, ACTION_KEY: action}
    if cut:
        n = shadow_parting(both[:, n_label:n_label + 3], both[:, n_state:n_state + 3], fps, shadow_horizon)
        frames = {k: v[:n] for k, v in frames.items()}
    return frames, info


#: the driver has parted from its shadow where their linear twists are further apart than this plus
#: ``SHADOW_RELATIVE`` times the shadow's speed (the learner's approach runs a little slower than kpam2's)
SHADOW_APART, SHADOW_RELATIVE = 0.010, 0.5  # m/s, 1


def shadow_parting(driver_v: np.ndarray, shadow_v: np.ndarray, fps: float, horizon: float) -> int:
    """How many frames of a shadowed episode to keep: all of them, or those before the first stretch of at least
    ``horizon`` seconds in which the driver's linear twist (N, 3) stayed apart from its shadow's (N, 3)."""
    apart = np.linalg.norm(driver_v - shadow_v, axis=1) > SHADOW_APART + SHADOW_RELATIVE * np.linalg.norm(shadow_v, axis=1)
    need = max(1, int(round(horizon * fps)))
    run = 0
    for k, a in enumerate(apart.tolist()):
        run = run + 1 if a else 0
        if run >= need:
            return k + 1 - run
    return len(apart)


def phase_vocabulary(infos: list[TrialInfo]) -> tuple[str, ...]:
    """Every phase the labelling agents of these trials went through, sorted."""
    names: set[str] = set()
    for info in infos:
        names.update(phase_name(msg.phase) for _, _, msg in read_messages(info.path, [label_phase_topic(info.trial)]))
    return tuple(sorted(names))


def dataset_task(selected: Selected, task: str | None) -> TaskSpec:
    """The one task of the dataset: ``task`` if given, else that of every selected trial."""
    tasks: dict[str, int] = {}
    for info in selected.infos:
        tasks[task_of(info.trial)] = tasks.get(task_of(info.trial), 0) + 1
    if task is None and len(tasks) > 1:
        held = ", ".join(f"{n} {name}" for name, n in sorted(tasks.items()))
        raise ExportError(f"a dataset holds one task, the selected trials hold several ({held}): "
                          "choose one with --task")
    try:
        return task_spec(task or next(iter(tasks)))
    except TaskError as err:
        raise ExportError(str(err)) from None


def provenance_row(episode_index: int, info: TrialInfo, n_frames: int) -> dict:
    t = info.trial
    inst = t.get("instance") or {}
    return {
        "episode_index": episode_index, "source_file": str(info.path.resolve()), "task": t.get("task"),
        "category": t.get("category"), "agent": t.get("agent"), "instance_id": inst.get("instance_id"),
        "instance_split": inst.get("split"), "seed": t.get("seed"), "trial_index": t.get("index"),
        "perception_error_m": (t.get("config") or {}).get("perception", {}).get("error"),
        "labels": labeler_of(t), "labels_from": "shadow" if t.get("shadow") else "driver",
        "perturbed": bool(t.get("perturbed")), "outcome": info.status,
        "duration_s": info.duration, "n_frames": n_frames,
    }


def _stats_in_feature_order(root: Path) -> None:
    """LeRobot aggregates the stats over a set of feature names, so ``meta/stats.json`` lists them in the order
    of the process's string hashing (another each run): written again in ``info.json``'s order of the features,
    the same values, so that the same export gives the same bytes."""
    from lerobot.utils.io_utils import load_json, write_json

    stats, order = load_json(root / "meta" / "stats.json"), load_json(root / "meta" / "info.json")["features"]
    write_json({k: stats[k] for k in [*order, *sorted(set(stats) - set(order))] if k in stats}, root / "meta" / "stats.json")


def _resampled(selected: Selected, fps: int, spec: TaskSpec, feature_config: FeatureConfig, shadow_horizon: float,
               progress: bool) -> list[tuple[dict, TrialInfo]]:
    """Every selected trial's frames (``episode_frames``); the damaged, those with gaps and shadowed ones cut
    to under a second are counted in ``selected.skipped`` instead."""
    from tqdm import tqdm

    episodes = []
    for info in tqdm(selected.infos, desc="resample", unit="trial", disable=not progress):
        try:
            frames, _ = episode = episode_frames(info.path, fps, spec, feature_config, shadow_horizon)
            if len(frames[ACTION_KEY]) < fps:
                selected.skip("parted from their shadow at once")
                continue
            episodes.append(episode)
        except TrialFileError as err:  # damaged in its messages (a chunk's CRC, a torn record): never exported
            selected.skip("damaged", str(err))
        except GapError as err:  # an imported log with a dropout: its frames would be guesses
            selected.skip("with gaps", str(err))
    return episodes


def export(files: list[Path], out: Path, repo_id: str, fps: int, progress: bool = True,
           feature_config: FeatureConfig = FeatureConfig(), shadow_horizon: float = 0.0, **filters) -> dict:
    """Write the dataset; returns a summary. Every trial is resampled before anything is written, so
    a refusal leaves no half dataset behind. ``shadow_horizon``: see ``shadow_parting``; a shadowed episode
    cut to under a second is left out."""
    import pandas as pd
    from tqdm import tqdm

    if filters.get("task"):
        try:
            task_spec(filters["task"])
        except TaskError as err:
            raise ExportError(str(err)) from None
    selected = select_trials(files, **filters)
    if not selected.infos:
        why = ", ".join(f"{v} {k}" for k, v in sorted(selected.skipped.items())) or "no trial files"
        raise ExportError(f"no successful trial to export ({why})")
    spec = dataset_task(selected, filters.get("task"))
    if feature_config.phases == ("*",):  # --phases: the vocabulary of the selected trials
        feature_config = replace(feature_config, phases=phase_vocabulary(selected.infos))
    episodes = _resampled(selected, fps, spec, feature_config, shadow_horizon, progress)
    if not episodes:
        raise ExportError(f"no undamaged successful trial to export ({len(selected.damaged)} damaged or with gaps)")

    offline_quiet_lerobot()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _no_image_embedding_without_images()
    ds = LeRobotDataset.create(repo_id, fps, features(spec, feature_config), root=out, robot_type="franka_panda",
                               use_videos=False)
    rows = []
    try:
        for ep, (frames, info) in enumerate(tqdm(episodes, desc="write", unit="episode", disable=not progress)):
            task = task_text(info.trial)
            n = len(frames[ACTION_KEY])
            for k in range(n):
                ds.add_frame({key: frames[key][k] for key in frames} | {"task": task})
            ds.save_episode()
            rows.append(provenance_row(ep, info, n))
        ds.finalize()
        _stats_in_feature_order(out)
        pd.DataFrame(rows).to_parquet(out / PROVENANCE_FILE, index=False)
        write_feature_config(out, feature_config)
    except BaseException:  # no half-written dataset is left to be mistaken for a whole one
        shutil.rmtree(out, ignore_errors=True)
        raise
    return {"episodes": len(rows), "frames": sum(r["n_frames"] for r in rows), "skipped": selected.skipped,
            "feature_config": feature_config,
            "damaged": selected.damaged}


def _no_image_embedding_without_images() -> None:
    """LeRobot's writer passes every episode through ``embed_images``, a row-by-row ``datasets.map`` that embeds
    image files' bytes: about 3 ms a frame, most of an export's time, and it changes nothing in a dataset with
    no feature to embed (every kpam2 dataset). Skip it for such a dataset, by the ``datasets`` library's own
    test (``require_storage_embed``, what ``embed_table_storage`` checks per column); others go through it."""
    from datasets.features.features import require_storage_embed
    from lerobot.datasets import dataset_writer

    embed = dataset_writer.embed_images
    if getattr(embed, "kpam2_skips_plain", False):
        return

    def embed_images(dataset):
        return embed(dataset) if require_storage_embed(dataset.features) else dataset

    embed_images.kpam2_skips_plain, embed_images.stock = True, embed
    dataset_writer.embed_images = embed_images


def read_provenance(root: str | os.PathLike):
    """The per-episode provenance table of an exported dataset (pandas DataFrame)."""
    import pandas as pd

    return pd.read_parquet(Path(root) / PROVENANCE_FILE)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kpam2-export",
                                description="Export successful trials to a LeRobotDataset (v3), offline.")
    p.add_argument("runs", nargs="+", help="trial files or folders of them (searched recursively)")
    p.add_argument("--out", required=True, help="dataset folder to create (must not exist)")
    p.add_argument("--repo-id", required=True, help="dataset name, e.g. local/kpam2_pegs (nothing is uploaded)")
    p.add_argument("--fps", type=int, default=50, help="frame rate of the dataset (default 50; at most the agent rate)")
    p.add_argument("--task", help="only trials of this task (default: the one task of the selected trials; "
                                  "a dataset holds one task)")
    p.add_argument("--category", help="only trials of this object category")
    p.add_argument("--agent", help="only trials driven by this agent (e.g. kpam2)")
    p.add_argument("--labeler", help="the trials this agent labelled: its own successes and the trials it shadowed "
                                     "(kpam2-record --shadow), whatever their outcome")
    p.add_argument("--shadow-horizon", type=float, default=0.0, metavar="S",
                   help="end a shadowed trial's episode where the driver has not followed its shadow for S seconds "
                        "(their linear twists more than 10 mm/s plus half the shadow's speed apart): from there the "
                        "shadow's labels are of its own phase, not of the driver's states (default 0: keep all)")
    p.add_argument("--history", default="", metavar="S[,S...]",
                   help="add the wrench and the keypoint's displacement this many seconds back, e.g. 0.1,0.3")
    p.add_argument("--elapsed", action="store_true", help="add the time since the closed loop began")
    p.add_argument("--fine", type=float, default=0.0, metavar="M",
                   help="also each --history displacement as tanh(dp / M), e.g. 0.0005: sub-millimetre steps of order one")
    p.add_argument("--contacts", action="store_true",
                   help="add a memory of touches read off the wrench: in contact, how many, since when, the slide since")
    p.add_argument("--phases", action="store_true",
                   help="a learned mode: the labelling agent's phase as extra action dimensions and the policy's "
                        "memory of its own phases in the observation (kpam2_data.imitation_features)")
    p.add_argument("--admittance", type=float, default=0.0, metavar="K",
                   help="the action's linear twist as a force target f* of the admittance law v = K (f - f*) that the "
                        "learned agent runs on the filtered force, K in m/s per N (e.g. 0.004); default: the twist")
    p.add_argument("--features-like", metavar="DATASET",
                   help="the features of this kpam2 dataset (its history, clock and phase vocabulary), e.g. to export "
                        "held-out episodes for kpam2-train --eval; instead of --history, --elapsed and --phases")
    p.add_argument("--split", choices=("train", "heldout"), help="only trials on instances of this split")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def parse_features(history: str, elapsed: bool, phases: bool = False, like: str | None = None,
                   contacts: bool = False, fine: float = 0.0, admittance: float = 0.0) -> FeatureConfig:
    if like is not None:
        if history or elapsed or phases or contacts or fine or admittance:
            raise ExportError("--features-like takes the features from that dataset: drop --history, --elapsed, "
                              "--phases, --contacts, --fine, --admittance")
        if not (Path(like) / "meta" / "info.json").is_file():
            raise ExportError(f"--features-like {like}: not a LeRobot dataset (no meta/info.json)")
        return read_feature_config(Path(like))
    try:
        lags = tuple(float(h) for h in history.split(",") if h.strip())
    except ValueError:
        raise ExportError(f"--history '{history}': expected positive seconds, e.g. 0.1,0.3") from None
    try:
        return FeatureConfig(history=lags, elapsed=elapsed, phases=("*",) if phases else (), contacts=contacts,
                             fine=fine, admittance=admittance)
    except ValueError as err:
        given = ((f"--history '{history}'", history), (f"--fine {fine:g}", fine), (f"--admittance {admittance:g}", admittance))
        flags = " ".join(flag for flag, on in given if on)
        raise ExportError(f"{flags}: {err}") from None


def main(argv: list[str] | None = None) -> int:
    offline_quiet_lerobot()
    args = _parser().parse_args(argv)
    out = Path(args.out)
    try:
        if args.fps <= 0:
            raise ExportError("--fps must be positive")
        if not (args.shadow_horizon >= 0 and np.isfinite(args.shadow_horizon)):
            raise ExportError("--shadow-horizon must be a number of seconds, 0 or more")
        if out.exists():
            raise ExportError(f"{out} already exists: choose a new --out (LeRobot never writes into an existing dataset)")
        feature_config = parse_features(args.history, args.elapsed, args.phases, args.features_like, args.contacts,
                                        args.fine, args.admittance)
        files = trial_files(args.runs)
        summary = export(files, out, args.repo_id, args.fps, progress=not args.quiet, feature_config=feature_config,
                         task=args.task, category=args.category, agent=args.agent, split=args.split,
                         labeler=args.labeler, shadow_horizon=args.shadow_horizon)
    except ExportError as err:
        print(f"kpam2-export: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    skipped = ", ".join(f"{v} {k}" for k, v in sorted(summary["skipped"].items()))
    print(f"kpam2-export: {summary['episodes']} episode(s), {summary['frames']} frames at {args.fps} fps -> {out}"
          f"{f' (not exported: {skipped})' if skipped else ''}")
    for why in summary["damaged"]:
        print(f"  not exported: {why}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
