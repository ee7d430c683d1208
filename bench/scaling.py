"""Parallel efficiency of kpam2-record: the same batch with 1 and 2 local workers and through Ray, in one process.

    .venv/bin/python bench/scaling.py [--trials 8] [--seconds S] [--agent kpam2] [--cpus 2]

Each run is ``recorders.cli.main`` (the command itself) into a fresh folder, timed from the call to
its return: pool and Ray worker start-up and imports included. Ray's local instance (``--cpus`` CPUs)
is started once before its run and timed apart, as a cluster outlives its batches. Prints the wall
times (and the local runs' CPU time: on a busy machine the wall times say little), the 2-worker
speedup over 1 worker, the Ray run's speed relative to 2 local workers, and whether the three runs
wrote the same bytes. The default is the task's own time limit: with ``--seconds 5`` a trial takes about
1 s and the batch measures the workers' start-up (0.3 s each) more than the trials.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import tempfile
import time
import warnings
from pathlib import Path


def _files(out: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(out.glob("*.mcap"))}


def _cpu_s() -> float:
    """CPU seconds of this process and its reaped children (the local pool's workers, not Ray's)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def timed_batch(batch: list[str], out: Path, *extra: str) -> tuple[float, float, dict[str, bytes]]:
    """Wall and CPU seconds of one ``kpam2-record`` run, and the files it wrote."""
    from recorders.cli import main as record_main

    start, cpu = time.perf_counter(), _cpu_s()
    assert record_main([*batch, "--out", str(out), *extra]) == 0
    return time.perf_counter() - start, _cpu_s() - cpu, _files(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=None,
                    help="time limit per trial (sim s; default: the task's own, as a real batch runs)")
    ap.add_argument("--agent", default="kpam2")
    ap.add_argument("--category", default="printed")
    ap.add_argument("--cpus", type=int, default=2, help="workers of the parallel runs and CPUs of the Ray instance")
    args = ap.parse_args()

    import ray

    batch = ["--task", "peg_hole", "--category", args.category, "--agent", args.agent, "--trials", str(args.trials),
             "--seed", "0", "--quiet", "--no-table"]
    if args.seconds is not None:
        batch += ["--time-limit", str(args.seconds)]
    with tempfile.TemporaryDirectory() as tmp:
        one, cpu_one, files_one = timed_batch(batch, Path(tmp) / "w1", "--workers", "1")
        many, cpu_many, files_many = timed_batch(batch, Path(tmp) / "w2", "--workers", str(args.cpus))
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            ray.init(address="local", num_cpus=args.cpus, include_dashboard=False, log_to_driver=False,
                     logging_level=logging.ERROR)
        ray_start = time.perf_counter() - start
        try:
            on_ray, _, files_ray = timed_batch(batch, Path(tmp) / "ray", "--backend", "ray")
        finally:
            ray.shutdown()
    print(f"{args.trials} trials of {args.agent} on {args.category}, "
          f"{'the default' if args.seconds is None else f'{args.seconds:g} s'} time limit, "
          f"{os.cpu_count()} cores here (load average {os.getloadavg()[0]:.1f} at the end)")
    print(f"local, 1 worker  : {one:6.1f} s  ({one / args.trials:.2f} s per trial; CPU {cpu_one:.1f} s)")
    print(f"local, {args.cpus} workers : {many:6.1f} s  (CPU {cpu_many:.1f} s, workers' start-up included)")
    print(f"ray, {args.cpus} CPUs     : {on_ray:6.1f} s  (+ {ray_start:.1f} s to start the local instance)")
    print(f"speedup {args.cpus} workers / 1 worker: {one / many:.2f}")
    print(f"ray / local {args.cpus} workers (speed): {many / on_ray:.2f}")
    differ = {run: [name for name in files_one if files.get(name) != files_one[name]]
              for run, files in (("2 workers", files_many), ("ray", files_ray))}
    same = len(files_one) == args.trials and not any(differ.values())
    print(f"same files from the three runs: {same}" + ("" if same else f" (differ from 1 worker's: {differ})"))


if __name__ == "__main__":
    main()
