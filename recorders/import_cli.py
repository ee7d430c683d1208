"""``kpam2-import``: turn robot logs (ROS bags) into kpam2 trial files.

    kpam2-import robot_run.bag more_runs/ --config franka.yaml --out runs/real

Each BAG is a ROS 1 ``.bag``, a ROS 2 bag folder (sqlite3 or mcap storage) or a bare ``.mcap``; the mapping
(``recorders.bag_mapping``) says which topics hold what. Every episode becomes one trial file
``<out>/<task>_<category>_<agent>_<episode>.mcap`` that ``kpam2-report``, ``kpam2-replay``, ``kpam2-export``
and ``kpam2-train`` read as they read simulated ones. A bag that is not the mapping's is one line and exit
2; the episode that was being written leaves no file, and the bags before it keep theirs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from recorders.bag_import import import_bag
from recorders.bag_mapping import MappingError, load_mapping
from recorders.bag_topics import BagError

EXIT_USAGE = 2


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kpam2-import", description="Import ROS 1 / ROS 2 bags as kpam2 trial files.")
    p.add_argument("bags", nargs="+", metavar="BAG", help="ROS 1 .bag files, ROS 2 bag folders or .mcap files")
    p.add_argument("--config", required=True, metavar="MAPPING.yaml", help="the topic mapping (README: Importing robot logs)")
    p.add_argument("--out", required=True, help="output folder for the trial files")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def run(args: argparse.Namespace) -> int:
    mapping_file = Path(args.config)
    m = load_mapping(mapping_file)
    out = Path(args.out)
    total, taken = 0, set()
    for bag in args.bags:
        start = time.monotonic()

        def progress(done: int, of: int, bag=bag) -> None:
            if not args.quiet:
                print(f"kpam2-import: {bag}: {done:,} of {of:,} messages", file=sys.stderr, flush=True)

        result = import_bag(Path(bag), m, out, mapping_file, progress, taken)
        total += len(result.trials)
        if not args.quiet:
            print(f"kpam2-import: {bag}: {len(result.trials)} trial(s), {result.ticks:,} ticks, {result.gaps:,} gap "
                  f"tick(s) skipped, {result.messages:,} messages in {time.monotonic() - start:.1f} s", flush=True)
            for path in result.trials:
                print(f"  {path}")
    if not args.quiet:
        print(f"kpam2-import: {total} trial file(s) in {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return run(args)
    except (MappingError, BagError) as err:
        print(f"kpam2-import: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        print("kpam2-import: interrupted; the trials of the bags imported so far are kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
