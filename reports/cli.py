"""``kpam2-report RUNS... --out DIR``: failure tables, contact metrics and plots of recorded trials.

Writes ``DIR/index.html`` (self-contained), ``DIR/report.md`` (+ ``DIR/plots/*.png``),
``DIR/trials.csv`` and ``DIR/trials.parquet`` (one row per readable trial).
Exit status: 0 (also when some files are unreadable: they are listed), 1 when no trial at all could
be read, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXIT_NO_TRIALS = 1
EXIT_USAGE = 2


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kpam2-report", description="Report on recorded kpam2 trial files.")
    p.add_argument("runs", nargs="+", metavar="RUNS", help="folders searched recursively for *.mcap and *.mcap.part")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for index.html, report.md, trials.csv/.parquet")
    p.add_argument("--workers", type=int, default=1, help="processes decoding trials whose metrics are not cached")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _check_args(args) -> str | None:
    missing = [r for r in args.runs if not Path(r).exists()]
    if missing:
        return f"no such folder: {missing[0]}"
    if args.workers < 1:
        return "--workers must be at least 1"
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return f"--out {out} is not a folder"
    return None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    problem = _check_args(args)
    if problem:
        print(f"kpam2-report: error: {problem}", file=sys.stderr)
        return EXIT_USAGE
    from reports.report import NoTrials, build_report

    try:
        result = build_report(args.runs, Path(args.out), workers=args.workers, progress=not args.quiet)
    except NoTrials as err:
        print(f"kpam2-report: error: {err}", file=sys.stderr)
        return EXIT_NO_TRIALS
    except OSError as err:
        print(f"kpam2-report: error: cannot write the report to {args.out}: {err.strerror or err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("kpam2-report: interrupted; metrics computed so far are cached", file=sys.stderr)
        return 130
    print(f"kpam2-report: {result.trials} trial(s) ({result.incomplete} incomplete), {result.unreadable} unreadable "
          f"file(s), metrics computed for {result.metrics_computed} -> {result.out / 'index.html'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
