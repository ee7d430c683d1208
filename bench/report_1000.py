"""kpam2-report over 1,000 trial files: fresh files (the recorder's metrics in their outcome, no cache),
the decoding path of older files (cold, then warm from the cache), and metadata-only reading against
decoding every message, in one process.

    .venv/bin/python bench/report_1000.py [--files 1000] [--decode-files 200] [--workers 2] [--data bench/_data]

Records a few real short trials once into ``<data>/source`` (kept for the next run, redone when they
lack the recorder's metrics), hard-links them to ``--files`` files in ``<data>/files`` (hard links share
their bytes, so the OS file cache holds them all after the first pass: the times are CPU, not disk), then times
1. the report of the fresh files, no cache (the target is under 10 s for 1,000 files: nothing decoded),
2. the report of ``--decode-files`` of them as if recorded before (the outcome's metrics ignored): every
   file decoded, ``--workers`` processes; then again, from the cache,
3. ``read_trial_info`` over all files against ``load_trial`` over the decoded ones.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

#: the source batch: (category, agent) x trials each, short trials of real recordings.
SOURCE = [("printed", "kpam2"), ("lego", "kpam2"), ("printed", "open_loop"), ("lego", "open_loop")]


def record_sources(folder: Path, trials_each: int, time_limit: float, workers: int) -> list[Path]:
    from recorders.cli import main as record_main

    for category, agent in SOURCE:
        rc = record_main(["--category", category, "--agent", agent, "--trials", str(trials_each), "--seed", "0",
                          "--time-limit", str(time_limit), "--workers", str(workers), "--quiet", "--no-table",
                          "--out", str(folder)])
        if rc != 0:
            raise SystemExit(f"recording the source trials failed (exit {rc})")
    return sorted(folder.glob("*.mcap"))


def link_files(sources: list[Path], folder: Path, count: int) -> list[Path]:
    """``count`` files named like trials, each a hard link to a source (copies where links fail); no caches."""
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.iterdir():
        old.unlink()
    files = []
    for j in range(count):
        path = folder / f"bench_{j:04d}.mcap"
        source = sources[j % len(sources)]
        try:
            os.link(source, path)
        except OSError:
            path.write_bytes(source.read_bytes())
        files.append(path)
    return files


def timed(fn):
    start = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--files", type=int, default=1000)
    ap.add_argument("--decode-files", type=int, default=200, help="files reported through the decoding path")
    ap.add_argument("--trials-each", type=int, default=3, help="source trials per (category, agent)")
    ap.add_argument("--time-limit", type=float, default=4.0, help="sim seconds per source trial")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--data", default=str(Path(__file__).parent / "_data"))
    args = ap.parse_args()

    import reports.metrics
    from kpam2_data.mcap_format import read_trial_info
    from kpam2_data.trial_arrays import load_trial
    from reports.report import build_report

    data = Path(args.data)
    sources = sorted((data / "source").glob("*.mcap"))
    fresh = all(reports.metrics.recorded_metrics(read_trial_info(s).outcome) for s in sources)
    if len(sources) < len(SOURCE) * args.trials_each or not fresh:
        for old in sources:
            old.unlink()
        sources = record_sources(data / "source", args.trials_each, args.time_limit, args.workers)
    files = link_files(sources, data / "files", args.files)
    out = data / "report"
    ticks = sum(read_trial_info(s).message_counts["/joint_states"] for s in sources) / len(sources)
    print(f"{len(files)} files, hard links to {len(sources)} real trials of {ticks:.0f} ticks on average")

    report, t_fresh = timed(lambda: build_report([data / "files"], out, workers=args.workers, progress=False))
    assert report.metrics_computed == 0
    older = link_files(sources, data / "older", args.decode_files)
    recorded = reports.metrics.recorded_metrics
    reports.metrics.recorded_metrics = lambda outcome: None  # as files recorded before: decoded
    try:
        cold, t_cold = timed(lambda: build_report([data / "older"], out, workers=args.workers, progress=False))
        warm, t_warm = timed(lambda: build_report([data / "older"], out, workers=args.workers, progress=False))
    finally:
        reports.metrics.recorded_metrics = recorded
    assert cold.metrics_computed == len(older) and warm.metrics_computed == 0
    _, t_info = timed(lambda: [read_trial_info(f) for f in files])
    _, t_load = timed(lambda: [load_trial(f) for f in older])

    n, m = len(files), len(older)
    print(f"report, {n} fresh files (recorder's metrics, no cache): {t_fresh:7.2f} s   target < 10 s: "
          f"{'met' if t_fresh < 10 else 'MISSED'}")
    print(f"report, {m} older files decoded ({args.workers} worker(s)): {t_cold:7.2f} s   ({t_cold / m * 1e3:.0f} ms/file)")
    print(f"report, {m} older files from the cache:        {t_warm:7.2f} s")
    print(f"read_trial_info, all {n} files:                 {t_info:7.2f} s   ({t_info / n * 1e3:.2f} ms/file)")
    print(f"load_trial, {m} files:                          {t_load:7.2f} s   ({t_load / m * 1e3:.1f} ms/file)")
    print(f"fresh report / decoding report, per file:      {(t_fresh / n) / (t_cold / m):.4f}")


if __name__ == "__main__":
    main()
