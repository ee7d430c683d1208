"""Parallel efficiency of kpam2-record: the same batch with 1 and 2 local workers and through Ray, in one process.

    .venv/bin/python bench/scaling.py [--trials 8] [--seconds S] [--agent kpam2] [--cpus 2] [--rounds 3]

Each run is ``recorders.cli.main`` (the command itself) into a fresh folder, timed from the call to
its return: pool and Ray worker start-up and imports included. Ray's local instance (``--cpus`` CPUs)
is started once before its run and timed apart, as a cluster outlives its batches. Prints the wall
times (and the local runs' CPU time: on a busy machine the wall times say little), the 2-worker
speedup over 1 worker, the Ray run's speed relative to 2 local workers, and whether the three runs
wrote the same bytes. The default is the task's own time limit: with ``--seconds 5`` a trial takes about
1 s and the batch measures the workers' start-up (0.3 s each) more than the trials.

The three runs are repeated ``--rounds`` times, interleaved (1 worker, 2 workers, Ray, then again), and the
ratios are given per round and as their median: one 8-trial batch on 2 shared cores moved by 10-20% between
runs of the same commit (1.72-2.06), more than the margin of the 1.8x target. This process imports the
recorder before the first round, so that round's 1-worker run does not pay the imports the later ones skip.
Each round first measures the machine's own ceiling: the same pure-Python loop in 1 and in 2 processes at
once. On this 2-vCPU KVM guest it gave 1.05-1.89x minutes apart: when the host is busy, two processes
do not get two cores' worth, whatever the batch does. So each round's speedups are also printed divided
by that round's ceiling (``/ machine``): the share of what the host allowed then that the batch got; the
target is at least 0.95. The ceiling is taken before the batch and the host moves in between (one round read
1.11 of it), so each run's time is also split from its batch log (``time_shares``); the share of the workers'
time spent in trials is the batch's own efficiency: a 6-trial batch on 2 workers loses 9-14% to its tail (one
worker waiting for the other's last trial), a 16-trial one 2-3%.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import statistics
import tempfile
import time
import warnings
from pathlib import Path

SPIN_STEPS = 30_000_000  # the ceiling's loop: about 2 s of one core here


def _files(out: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(out.glob("*.mcap"))}


def _cpu_s() -> float:
    """CPU seconds of this process and its reaped children (the local pool's workers, not Ray's)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def timed_batch(batch: list[str], out: Path, *extra: str) -> tuple[float, float, dict[str, bytes], dict]:
    """Wall and CPU seconds of one ``kpam2-record`` run, the files it wrote, and where its wall time went
    (``time_shares``)."""
    from recorders.cli import main as record_main, read_batch_log

    start, cpu, began = time.perf_counter(), _cpu_s(), time.time()
    assert record_main([*batch, "--out", str(out), *extra]) == 0
    wall = time.perf_counter() - start
    return wall, _cpu_s() - cpu, _files(out), time_shares(read_batch_log(out), began, began + wall)


def time_shares(log: list[dict], began: float, ended: float) -> dict:
    """Where a run's workers' time went, from its batch log (each trial's worker, start and wall time): the
    share of workers x run time spent in trials (``trials``), before a worker's first trial (``start``: its
    process start, imports), after its last (``tail``: waiting for the others' last trials, the imbalance of a
    small batch), and between its trials; ``trial_cpu_s``, the CPU seconds of all trials. Only the workers that
    ran a trial are in the log, so only they are counted (``workers``)."""
    by_worker: dict = {}
    for line in log:
        by_worker.setdefault((line["host"], line["pid"]), []).append((line["started"], line["wall_s"]))
    span = max(ended - began, 1e-9) * max(len(by_worker), 1)
    runs = [sorted(v) for v in by_worker.values()]
    busy = sum(w for v in runs for _, w in v)
    start = sum(max(v[0][0] - began, 0.0) for v in runs)
    tail = sum(max(ended - (v[-1][0] + v[-1][1]), 0.0) for v in runs)
    return {"trials": busy / span, "start": start / span, "tail": tail / span,
            "between": max(1.0 - (busy + start + tail) / span, 0.0), "workers": len(runs),
            "trial_cpu_s": sum(line["cpu_s"] for line in log)}


def _spin(go, n: int) -> None:
    go.wait()
    total = 0
    for i in range(n):
        total += i * i


def machine_ceiling(cpus: int, n: int = SPIN_STEPS, repeats: int = 3) -> float:
    """How many times one process's throughput ``cpus`` processes get here now: the same pure-Python loop
    in 1, then in ``cpus`` processes at once, timed from a common start once they are up; each ``repeats``
    times, interleaved, the fastest of each kept (a slow single run, slowed by something else on the host
    such as a Ray instance still shutting down, would otherwise raise the ceiling past ``cpus``). No batch
    can scale past it."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")

    def run(k: int) -> float:
        go = ctx.Event()
        procs = [ctx.Process(target=_spin, args=(go, n)) for _ in range(k)]
        for proc in procs:
            proc.start()
        time.sleep(1.0)  # let them start up and wait
        start = time.perf_counter()
        go.set()
        for proc in procs:
            proc.join()
        return time.perf_counter() - start

    ones, manys = [], []
    for _ in range(repeats):
        ones.append(run(1))
        manys.append(run(cpus))
    return cpus * min(ones) / min(manys)


def efficiency(r: dict, key: str) -> float:
    """A round's speedup of run ``key`` over 1 worker, divided by the machine's ceiling measured just
    before it: 1.0 is all a busy or quiet host allowed then."""
    return r["one"] / r[key] / r["ceiling"]


def one_round(batch: list[str], tmp: Path, cpus: int, spin_steps: int = SPIN_STEPS) -> dict:
    """The three runs of one round: wall seconds (and the local runs' CPU seconds) and their files, and
    the machine's own ceiling measured just before them."""
    import ray

    ceiling = machine_ceiling(cpus, spin_steps)
    one, cpu_one, files_one, shares_one = timed_batch(batch, tmp / "w1", "--workers", "1")
    many, cpu_many, files_many, shares_many = timed_batch(batch, tmp / "w2", "--workers", str(cpus))
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.ERROR)
    ray_start = time.perf_counter() - start
    try:
        on_ray, _, files_ray, shares_ray = timed_batch(batch, tmp / "ray", "--backend", "ray")
    finally:
        ray.shutdown()
        time.sleep(3.0)  # Ray's processes take a moment to exit: not beside the next round's ceiling
    differ = {run: [name for name in files_one if files.get(name) != files_one[name]]
              for run, files in (("2 workers", files_many), ("ray", files_ray))}
    return {"ceiling": ceiling, "one": one, "cpu_one": cpu_one, "many": many, "cpu_many": cpu_many, "ray": on_ray,
            "ray_start": ray_start, "shares": {"one": shares_one, "many": shares_many, "ray": shares_ray},
            "complete": len(files_one) == int(batch[batch.index("--trials") + 1]),
            "differ": {k: v for k, v in differ.items() if v}}


def print_shares(rounds: list[dict], cpus: int) -> None:
    """Where each run's workers x wall time went (``time_shares``): what a parallel run loses against the
    machine's ceiling is its workers' start-up, the tail of a small batch, and trials run slower side by side
    (their CPU seconds against the 1-worker run's)."""
    print(f"| round | run | workers | in trials | start-up | tail | between trials | trials' CPU (s) | / 1 worker's |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k, r in enumerate(rounds, 1):
        base = r["shares"]["one"]["trial_cpu_s"]
        for key, what in (("one", "1 worker"), ("many", f"{cpus} workers"), ("ray", f"ray, {cpus} CPUs")):
            t = r["shares"][key]
            print(f"| {k} | {what} | {t['workers']} | {t['trials']:.0%} | {t['start']:.0%} | {t['tail']:.0%} "
                  f"| {t['between']:.0%} | {t['trial_cpu_s']:.1f} | {t['trial_cpu_s'] / max(base, 1e-9):.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=None,
                    help="time limit per trial (sim s; default: the task's own, as a real batch runs)")
    ap.add_argument("--agent", default="kpam2")
    ap.add_argument("--category", default="printed")
    ap.add_argument("--cpus", type=int, default=2, help="workers of the parallel runs and CPUs of the Ray instance")
    ap.add_argument("--rounds", type=int, default=3, help="times the three runs are repeated, interleaved")
    ap.add_argument("--spin-steps", type=int, default=SPIN_STEPS, help="length of the ceiling's loop")
    args = ap.parse_args()

    batch = ["--task", "peg_hole", "--category", args.category, "--agent", args.agent, "--trials", str(args.trials),
             "--seed", "0", "--quiet", "--no-table"]
    if args.seconds is not None:
        batch += ["--time-limit", str(args.seconds)]
    import recorders.episode  # noqa: F401 - the driver's imports, paid before any run is timed

    rounds = []
    for _ in range(args.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            rounds.append(one_round(batch, Path(tmp), args.cpus, args.spin_steps))
    print(f"{args.trials} trials of {args.agent} on {args.category}, "
          f"{'the default' if args.seconds is None else f'{args.seconds:g} s'} time limit, "
          f"{os.cpu_count()} cores here (load average {os.getloadavg()[0]:.1f} at the end)")
    print(f"| round | machine: {args.cpus} procs / 1 | 1 worker (s) | {args.cpus} workers (s) | ray, {args.cpus} CPUs (s) "
          f"| {args.cpus} workers / 1 | ray / 1 | ray / {args.cpus} workers (speed) "
          f"| {args.cpus} workers / 1 / machine | ray / 1 / machine |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for k, r in enumerate(rounds, 1):
        print(f"| {k} | {r['ceiling']:.2f} | {r['one']:.1f} (CPU {r['cpu_one']:.1f}) | {r['many']:.1f} (CPU {r['cpu_many']:.1f}) "
              f"| {r['ray']:.1f} (+ {r['ray_start']:.1f} start) | {r['one'] / r['many']:.2f} "
              f"| {r['one'] / r['ray']:.2f} | {r['many'] / r['ray']:.2f} "
              f"| {efficiency(r, 'many'):.2f} | {efficiency(r, 'ray'):.2f} |")
    for key, what in (("many", f"{args.cpus} workers"), ("ray", f"ray on {args.cpus} CPUs")):
        print(f"median speedup {what} / 1 worker: {statistics.median(r['one'] / r[key] for r in rounds):.2f}; "
              f"over the machine's ceiling of its round: {statistics.median(efficiency(r, key) for r in rounds):.2f}")
    print(f"median machine ceiling ({args.cpus} processes of a pure-Python loop / 1): "
          f"{statistics.median(r['ceiling'] for r in rounds):.2f}")
    print_shares(rounds, args.cpus)
    for key, what in (("many", f"{args.cpus} workers"), ("ray", f"ray on {args.cpus} CPUs")):
        print(f"median share of {what}' time in trials: {statistics.median(r['shares'][key]['trials'] for r in rounds):.2f} "
              f"(the batch's own efficiency, from its log: what start-up and the tail cost, whatever the ceiling read)")
    same = all(r["complete"] and not r["differ"] for r in rounds)
    print(f"same files from every run: {same}" + ("" if same else f" ({[r['differ'] for r in rounds]})"))


if __name__ == "__main__":
    main()
