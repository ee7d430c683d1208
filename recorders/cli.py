"""``kpam2-record``: run a batch of simulated trials and write one MCAP file per trial.

    kpam2-record --task peg_hole --category printed --agent kpam2 --trials 20 --seed 0 --out runs/a

Trial ``i`` of a batch draws everything from the generator seeded with (seed, i), so a batch can be
split, resumed or run on several workers and still give the same files. Finished trials are final
files ``<out>/<task>_<category>[_<split>]_<agent>_s<seed>_<i>.mcap``; a trial in progress is a ``.part`` file,
so a crash or a kill loses at most the trials that were running. Re-running the same command skips
finished trials and redoes unfinished ones. ``--backend ray`` runs one Ray task per trial on a local
instance or a cluster (``recorders.ray_backend``) and writes the same files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from kpam2_data.agent_spec import checkpoint_paths
from recorders.trial_file import run_one

EXIT_USAGE = 2
DEFAULT_CATEGORY = {"peg_hole": "printed", "wiping": "erasers", "place": "mugs"}


class UsageError(Exception):
    pass


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kpam2-record", description="Record simulated kPAM 2.0 trials to MCAP.")
    p.add_argument("--task", default="peg_hole", help="task: peg_hole, wiping or place")
    p.add_argument("--category", default=None,
                   help="object category of the task from the objects file (built in: peg_hole printed (default), lego, "
                        "usb; wiping erasers (default); place mugs (default))")
    p.add_argument("--agent", default="kpam2",
                   help="agent: kpam2, open_loop, pose_icp (peg_hole and place) or lerobot:PATH (a LeRobot "
                        "pretrained_model folder)")
    p.add_argument("--agent-option", action="append", default=[], metavar="KEY=VALUE",
                   help="set a field of the agent's config, e.g. tilt_deg=6 (repeatable)")
    p.add_argument("--task-option", action="append", default=[], metavar="KEY=VALUE",
                   help="set a field of the simulated task's config, e.g. board_tilt_deg=5 or board_x=[0.5,0.6] (repeatable)")
    p.add_argument("--pick", action="store_true",
                   help="peg_hole, wiping: the peg or the eraser lies on the table and is picked up first "
                        "(pick-then-insert, the eraser pick; --task-option pick=true)")
    p.add_argument("--trials", type=int, default=10, help="number of trials in the batch")
    p.add_argument("--seed", type=int, default=0, help="batch seed")
    p.add_argument("--out", required=True, help="output folder for the .mcap files")
    p.add_argument("--objects", default=None, help="YAML file of object categories (default: the built-in one)")
    p.add_argument("--split", choices=("train", "heldout"), default=None, help="draw only instances of this split")
    p.add_argument("--perception-error", default="5", metavar="MM[,MM...]",
                   help="keypoint detection error in millimetres (default 5); a list such as 0,2,4,6,8 is a "
                        "sweep: trial i gets the (i mod length)-th value")
    p.add_argument("--two-step", action="store_true",
                   help="peg_hole: the arm moves the wrist camera over the first detection of the hole and looks again "
                        "from --look-distance (the error in proportion: 2 mm at 0.32 m for 5 mm at 0.8 m)")
    p.add_argument("--look-distance", type=float, default=0.32, metavar="M",
                   help="the wrist camera's height above the first detection at the second look (default 0.32)")
    p.add_argument("--perturb", default=None, metavar="on|KEY=VALUE,...",
                   help="corrective data: execute the agent's twist plus a piecewise-constant perturbation, log the "
                        "clean command as the label (recorders.corrective.PerturbConfig: linear_xy, linear_z, "
                        "angular, hold, duty, source; 'on' for the defaults; source=shadow: the perturbed holds "
                        "execute the --shadow agent's command, DAgger's mixture)")
    p.add_argument("--shadow", default=None, metavar="AGENT",
                   help="corrective data: run AGENT (e.g. kpam2) in shadow of --agent on the same observations and "
                        "log its command as the label; it is never executed")
    p.add_argument("--shadow-option", action="append", default=[], metavar="KEY=VALUE",
                   help="set a field of the shadow agent's config (repeatable)")
    p.add_argument("--sensor", choices=("wrist_ft", "joint_torque"), default="wrist_ft",
                   help="the agents' virtual sensor and the force guard: the wrist F/T moved to the keypoint, or "
                        "eq. (1) on the external joint torques (default wrist_ft)")
    p.add_argument("--no-sensor-noise", action="store_true", help="noise-free sensors (for debugging only)")
    p.add_argument("--time-limit", type=float, default=40.0, metavar="S", help="sim seconds per trial (default 40)")
    p.add_argument("--workers", type=int, default=1,
                   help="parallel worker processes (with --backend ray and no --address: the local instance's CPUs)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: a process pool on this machine (default); ray: one Ray task per trial")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                   help="with --backend ray: the Ray cluster to run on (auto: the running one); unset: start a local instance")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-table", action="store_true", help="print only the one-line summary, not the folder's table")
    return p


def _parse_option(text: str, flag: str = "--agent-option"):
    from kpam2_data.options import parse_key_value

    try:
        return parse_key_value(text, flag)
    except ValueError as err:
        raise UsageError(str(err)) from None


MAX_AGENT_SLUG = 64  # characters of a trial file name's agent part: file names stay under the system's 255


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-") or "agent"


def agent_slug(agent: str) -> str:
    """The agent's part of a trial file name. A checkpoint ``lerobot:RUN/checkpoints/STEP/pretrained_model``
    is ``lerobot-RUN-STEP-<hash of its resolved path>``: short, and two checkpoints never share a name; so is
    any agent that takes a checkpoint (``handover:...``: ``handover-RUN-STEP-<hash>``), and one that takes
    several (``ensemble:A,B,C``: ``ensemble-<A's RUN-STEP>-x3-<hash of all>``)."""
    import hashlib

    paths = [Path(p).expanduser() for p in checkpoint_paths(agent)]
    if not paths:
        slug = _slug(agent)
        return slug if len(slug) <= MAX_AGENT_SLUG else f"{slug[:MAX_AGENT_SLUG - 7]}-{hashlib.sha1(agent.encode()).hexdigest()[:6]}"
    name = _run_step(paths[0]) + (f"-x{len(paths)}" if len(paths) > 1 else "")
    digest = hashlib.sha1(",".join(str(p.resolve()) for p in paths).encode()).hexdigest()[:6]
    return f"{agent.partition(':')[0]}-{_slug(name)}-{digest}"


def _run_step(path: Path) -> str:
    """``RUN-STEP`` of ``RUN/checkpoints/STEP/pretrained_model``, else the folder's name."""
    parts = path.parts
    if len(parts) >= 3 and parts[-1] == "pretrained_model" and "checkpoints" in parts[:-2]:
        k = len(parts) - 1 - parts[::-1].index("checkpoints")
        return f"{parts[k - 1] if k > 0 else 'run'}-{parts[k + 1]}"
    return path.name or "checkpoint"


def trial_slug(config) -> str:
    """Agent and its options, and the corrective data's marks: ``-perturbed``, ``-shadow-<agent>``."""
    slug = agent_slug(config.agent) + options_slug(config.agent_options)
    if config.perturb is not None:
        slug += "-perturbed"
    if config.shadow:
        slug += f"-shadow-{agent_slug(config.shadow)}{options_slug(config.shadow_options)}"
    return slug


def options_slug(options: dict) -> str:
    """``-o<hash>`` of an agent's ``--agent-option``s (none: nothing): one agent with other options is another
    agent, so a batch with them never takes a trial of the same agent without them for one of its own."""
    if not options:
        return ""
    import hashlib

    return "-o" + hashlib.sha1(json.dumps(options, sort_keys=True, default=str).encode()).hexdigest()[:6]


def build_config(args):
    """Validate the command line; every problem is a UsageError with one line."""
    from policies.agents import AgentError, make_agent
    from recorders.episode import TrialConfig, check_reachable, runnable_tasks
    from sim_dart.catalog import load_categories
    from sim_dart.objects import ObjectsError
    from sim_dart.perception import PerceptionConfig
    from sim_dart.sensors import SensorNoise

    tasks = runnable_tasks()
    if args.task not in tasks:
        raise UsageError(f"unknown task '{args.task}' (known: {', '.join(tasks)})")
    try:
        categories = load_categories(args.objects, args.task)
    except ObjectsError as err:
        raise UsageError(str(err)) from None
    if args.category is None:
        args.category = DEFAULT_CATEGORY.get(args.task) or next(iter(categories), "")
    if args.category not in categories:
        raise UsageError(f"unknown category '{args.category}' for task '{args.task}' (known: {', '.join(categories) or 'none'})")
    options = dict(_parse_option(o) for o in args.agent_option)
    try:
        driver = make_agent(args.agent, options, args.task, args.category)
    except (AgentError, TypeError) as err:
        raise UsageError(str(err)) from None
    perturb, shadow_options = corrective_options(args, driver)
    for name, value, lo in (("--trials", args.trials, 1), ("--workers", args.workers, 1)):
        if value < lo:
            raise UsageError(f"{name} must be at least {lo}")
    if args.address is not None and args.backend != "ray":
        raise UsageError("--address needs --backend ray")
    errors_mm = parse_error_list(args.perception_error)
    for name, value in (("--look-distance", args.look_distance), ("--time-limit", args.time_limit)):
        if not (math.isfinite(value) and value > 0):
            raise UsageError(f"{name} must be a positive number")
    instances = categories[args.category]
    if args.split and not any(i.split == args.split for i in instances):
        raise UsageError(f"category '{args.category}' has no '{args.split}' instances")
    config = TrialConfig(
        task=args.task, category=args.category, agent=args.agent, agent_options=options,
        perception=PerceptionConfig(error=errors_mm[0] / 1000.0, two_step=args.two_step,
                                    look_distance=args.look_distance),
        sensor_noise=SensorNoise.off() if args.no_sensor_noise else SensorNoise(),
        split=args.split, time_limit=args.time_limit, task_config=task_config(args),
        perturb=perturb, shadow=args.shadow, shadow_options=shadow_options, sensor=args.sensor)
    try:
        check_reachable(config, instances)
    except ValueError as err:
        raise UsageError(str(err)) from None
    return config, instances, errors_mm


def corrective_options(args, driver):
    """``--perturb`` and ``--shadow`` (with its options) for the ``driver`` agent, checked:
    ``(PerturbConfig | None, shadow options)``."""
    from policies.agents import AgentError, make_agent
    from recorders.corrective import parse_perturb
    from recorders.episode import shadow_rate_error

    perturb = None
    if args.perturb is not None:
        try:
            perturb = parse_perturb(args.perturb)
        except ValueError as err:
            raise UsageError(str(err)) from None
    options = dict(_parse_option(o, "--shadow-option") for o in args.shadow_option)
    if options and not args.shadow:
        raise UsageError("--shadow-option needs --shadow")
    if args.shadow:
        if args.shadow == args.agent:
            raise UsageError("--shadow: the shadow agent is the driving agent itself")
        try:
            shadow = make_agent(args.shadow, options, args.task, args.category)
        except (AgentError, TypeError) as err:
            raise UsageError(f"--shadow: {err}") from None
        why = shadow_rate_error(driver, shadow)
        if why:
            raise UsageError(why)
    if perturb is not None and perturb.source == "shadow" and not args.shadow:
        raise UsageError("--perturb source=shadow needs --shadow (the agent whose command the perturbed holds execute)")
    return perturb, options


def task_config(args):
    """The simulated task's config with ``--task-option`` fields set; every problem is one line."""
    from sim_dart.tasks import sim_task_class, sim_task_names

    cls = sim_task_class(args.task).config_cls
    options = dict(_parse_option(o, "--task-option") for o in args.task_option)
    known = {f.name: f for f in dataclasses.fields(cls)}
    if getattr(args, "pick", False):
        if "pick" not in known:
            optional = [n for n in sim_task_names() if "pick" in {f.name for f in dataclasses.fields(sim_task_class(n).config_cls)}]
            raise UsageError(f"--pick: task '{args.task}' has no pick option (it is for {', '.join(optional)})")
        options["pick"] = True
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise UsageError(f"task '{args.task}' has no option(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    default = cls()
    for key, value in options.items():
        kind = type(getattr(default, key))
        if kind is tuple and isinstance(value, list):
            options[key] = value = tuple(value)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            options[key] = value = float(value)
        if not isinstance(value, kind) or (kind is tuple and len(value) != len(getattr(default, key))):
            raise UsageError(f"--task-option {key}: expected {_shape(getattr(default, key))}, got {value!r}")
    try:
        return dataclasses.replace(default, **options)
    except ValueError as err:
        raise UsageError(f"--task-option: {err}") from None


def _shape(value) -> str:
    if isinstance(value, tuple):
        return f"a list of {len(value)} numbers like {list(value)}"
    return f"a {type(value).__name__} like {value!r}"


def parse_error_list(text: str) -> list[float]:
    """``--perception-error``: one value or a comma-separated list, millimetres, each finite and >= 0."""
    values = []
    for item in str(text).split(","):
        try:
            value = float(item)
        except ValueError:
            raise UsageError(f"--perception-error '{text}' is not a number or a comma-separated list of numbers") from None
        if not math.isfinite(value) or value < 0:
            raise UsageError(f"--perception-error must be a non-negative number (got '{item.strip()}')")
        values.append(value)
    return values


def config_for_trial(config, errors_mm: list[float], index: int):
    """The batch config with trial ``index``'s perception error of the sweep (the same config for one value)."""
    if len(errors_mm) == 1:
        return config
    perception = dataclasses.replace(config.perception, error=errors_mm[index % len(errors_mm)] / 1000.0)
    return dataclasses.replace(config, perception=perception)


def _prepare_out(out: str) -> Path:
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".kpam2-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UsageError(f"cannot write to output folder {out}: {err.strerror or err}") from None
    return path


def trial_path(out: Path, config, seed: int, index: int) -> Path:
    # The split is part of the name: the same seed on train and held-out instances is a different trial; so
    # is a pick, a second look, or the virtual sensor from the joint torques (one folder may hold both, and a
    # resumed batch must not take one for the other).
    split = f"_{config.split}" if config.split else ""
    pick = "_pick" if getattr(config.task_config, "pick", False) else ""
    two_step = "_two-step" if config.perception.two_step else ""
    sensor = "_joint-torque" if config.sensor == "joint_torque" else ""
    return out / (f"{config.task}_{config.category}{pick}{two_step}{sensor}{split}_{trial_slug(config)}"
                  f"_s{seed}_{index:04d}.mcap")


def _exit_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Worker initializer: a worker whose batch process is gone (killed) exits instead of running on.
    Left alone it finishes its trial and more; its ``.part`` file is redone when the batch is resumed."""
    def watch():
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="kpam2-parent-watch", daemon=True).start()


def summarize(out: Path) -> str:
    """#failure/#trial (rate) per task, category and agent over every trial file in the folder."""
    from kpam2_data.mcap_format import TrialFileError, read_trial_info

    rows: dict[tuple, list] = {}
    incomplete = 0
    for f in sorted(out.glob("*.mcap")):
        try:
            info = read_trial_info(f)
        except TrialFileError:
            incomplete += 1
            continue
        if info.status == "incomplete":
            incomplete += 1
            continue
        key = (info.trial.get("task"), info.trial.get("category"), info.trial.get("agent"))
        rows.setdefault(key, []).append(info.outcome)
    lines = ["| task | category | agent | #failure/#trial (rate) | failure reasons |", "|---|---|---|---|---|"]
    for (task, cat, agent), outcomes in sorted(rows.items()):
        fails = [o for o in outcomes if not o.get("success")]
        reasons: dict[str, int] = {}
        for o in fails:
            reasons[o.get("reason", "?")] = reasons.get(o.get("reason", "?"), 0) + 1
        why = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "-"
        lines.append(f"| {task} | {cat} | {agent} | {len(fails)}/{len(outcomes)} ({len(fails) / len(outcomes):.0%}) | {why} |")
    if incomplete:
        lines.append(f"({incomplete} incomplete or unreadable file(s) not counted)")
    return "\n".join(lines)


def pending_trials(out: Path, config, seed: int, trials: int) -> list[tuple[int, Path]]:
    """The trials of the batch still to run: a finished file is kept (resume without duplicating), a
    ``.part`` left by a killed run is removed and its trial redone."""
    from kpam2_data.mcap_format import part_path

    todo = []
    for i in range(trials):
        path = trial_path(out, config, seed, i)
        if path.exists():
            continue
        part = part_path(path)
        if part.exists():
            part.unlink()
        todo.append((i, path))
    return todo


#: one JSON line per trial file a batch finished in this folder: where it ran (see ``BatchLog``)
BATCH_LOG = "kpam2-record.jsonl"


class BatchLog:
    """``<out>/kpam2-record.jsonl``: for every trial file a batch finishes, one line saying where and
    when it ran: ``{"file", "index", "backend": "local"|"ray", "host", "node_id" (Ray's node, else null),
    "pid", "started" (Unix time, s), "wall_s", "cpu_s" (the worker's CPU seconds in the trial)}``, appended
    as the file lands. The trial files themselves never name a machine (the same
    config and seed give the same bytes wherever they run), so this is their run provenance. A resumed
    batch appends the trials it ran; a trial Ray reran after losing a node has one line, its final run's."""

    def __init__(self, out: Path, backend: str) -> None:
        self.path, self.backend = out / BATCH_LOG, backend

    def finished(self, path: Path, result: dict) -> None:
        if not path.exists():  # a trial that never started leaves no file and no line
            return
        line = {"file": path.name, "index": result["index"], "backend": self.backend, **result["ran_on"]}
        with self.path.open("a") as f:
            f.write(json.dumps(line) + "\n")


def read_batch_log(out: Path) -> list[dict]:
    """The lines of ``out``'s batch log (none when no batch wrote one)."""
    path = Path(out) / BATCH_LOG
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def run_local(jobs: list, instances, seed: int, workers: int, done) -> list[dict]:
    """``jobs`` (index, trial config, path) in this process or a pool of ``workers`` processes; ``done(path,
    result)`` as each one finishes."""
    results = []
    if workers == 1 or len(jobs) <= 1:
        for i, cfg, path in jobs:
            results.append(run_one(cfg, instances, seed, i, str(path)))
            done(path, results[-1])
        return results
    import multiprocessing

    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_exit_with_parent, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(run_one, cfg, instances, seed, i, str(path)): path for i, cfg, path in jobs}
        for fut in as_completed(futures):
            results.append(fut.result())
            done(futures[fut], results[-1])
    return results


def ray_config(args):
    """``--backend ray``'s settings, checked (Ray installed, the address answers) before any trial runs."""
    from recorders import ray_backend

    config = ray_backend.RayConfig(address=args.address, num_cpus=args.workers)
    try:
        ray_backend.check(config)
    except ray_backend.RayBackendError as err:
        raise UsageError(str(err)) from None
    return config


def run_ray(config, jobs: list, instances, seed: int, done) -> list[dict]:
    from recorders import ray_backend

    try:
        return ray_backend.run_batch(config, jobs, instances, seed, done)
    except ray_backend.RayBackendError as err:
        raise UsageError(str(err)) from None


def record(args) -> int:
    config, instances, errors_mm = build_config(args)
    backend = ray_config(args) if args.backend == "ray" else None
    out = _prepare_out(args.out)
    todo = pending_trials(out, config, args.seed, args.trials)
    jobs = [(i, config_for_trial(config, errors_mm, i), path) for i, path in todo]
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc=f"{config.category}/{config.agent}", unit="trial", disable=args.quiet or not jobs)
    log = BatchLog(out, "ray" if backend is not None else "local")

    def done(path: Path, result: dict) -> None:
        log.finished(path, result)
        bar.update(1)

    if backend is not None and jobs:
        results = run_ray(backend, jobs, instances, args.seed, done)
    else:
        results = run_local(jobs, instances, args.seed, args.workers, done)
    bar.close()
    ok = sum(1 for r in results if r.get("success"))
    not_run = [r for r in results if r.get("reason") in ("setup_error", "worker_lost")]
    skipped = args.trials - len(todo)
    print(f"kpam2-record: {len(results)} trial(s) run ({ok} succeeded, {len(results) - ok} failed)"
          f"{f', {skipped} already recorded' if skipped else ''} -> {out}")
    for r in not_run:
        print(f"  trial {r['index']}: not run: {r['detail']}")
    if not args.no_table:
        print(summarize(out))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return record(args)
    except UsageError as err:
        print(f"kpam2-record: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # output piped into head and the like
        return 0
    except KeyboardInterrupt:
        print("kpam2-record: interrupted; finished trials are kept, re-run the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
