"""``kpam2-import`` against rosbags' bare iteration of the same bag, and its peak memory as bags grow.

    .venv/bin/python bench/import_rate.py [--sizes-mb 100,1000] [--kind mcap] [--data bench/_data]

Records one real simulated trial once (``<data>/source``), writes it as a robot's bag (``tests/bag_helpers``:
joint states and FrankaState at 1 kHz, the wrist F/T at 500 Hz, /tf at 100 Hz, the command twist) played
again and again until the bag is each size, then, each in a fresh process, iterates the bag with rosbags
(``AnyReader``, every message deserialized: the bare cost of reading it) and imports it. Prints messages per
second of both, their ratio (the goal: at least 0.5), and the peak resident memory of each (flat from the
smallest bag to the largest: the import streams).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the bag writer the import tests use


def _bag_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size


def child_bare(bag: Path) -> dict:
    from rosbags.highlevel import AnyReader

    start, n = time.perf_counter(), 0
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return {"messages": n, "seconds": time.perf_counter() - start}


def child_import(bag: Path, mapping: Path, out: Path) -> dict:
    from recorders.bag_import import import_bag
    from recorders.bag_mapping import load_mapping

    m = load_mapping(mapping)
    start = time.perf_counter()
    result = import_bag(bag, m, out)
    return {"messages": result.messages, "seconds": time.perf_counter() - start, "ticks": result.ticks}


def peak_rss_mb() -> float:
    """This process's peak resident memory (VmHWM: per address space, so it starts afresh at exec, where
    getrusage's maximum keeps the parent's)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_child(*args: str) -> dict:
    done = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True, cwd=ROOT)
    if done.returncode != 0:
        raise SystemExit(f"bench child {args[0]} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def source_trial(data: Path, seconds: float) -> Path:
    from recorders.cli import main as record_main

    folder = data / "source"
    found = sorted(folder.glob("*.mcap"))
    if found:
        return found[0]
    rc = record_main(["--category", "printed", "--agent", "kpam2", "--trials", "1", "--seed", "0", "--time-limit",
                      str(seconds), "--quiet", "--no-table", "--out", str(folder)])
    if rc != 0:
        raise SystemExit(f"recording the source trial failed (exit {rc})")
    return sorted(folder.glob("*.mcap"))[0]


def make_bags(data: Path, trial: Path, sizes_mb: list[float], kind: str) -> tuple[list[Path], Path]:
    import yaml

    from bag_helpers import BagPlan, franka_mapping, write_bag
    from kpam2_data.trial_arrays import load_trial

    a = load_trial(trial)
    plan = BagPlan(kind, dropout=None)
    one = data / ("one.bag" if kind == "ros1" else "one")
    shutil.rmtree(one, ignore_errors=True) if one.is_dir() else one.unlink(missing_ok=True)
    per_pass = _bag_size(write_bag(one, a, plan))
    bags = []
    for mb in sizes_mb:
        path = data / (f"bag_{mb:g}mb.bag" if kind == "ros1" else f"bag_{mb:g}mb")
        repeats = max(1, math.ceil(mb * 1e6 / per_pass))
        if not path.exists():
            print(f"writing {path.name}: {repeats} passes of the trial ...", file=sys.stderr, flush=True)
            write_bag(path, a, plan, repeats=repeats)
        bags.append(path)
    mapping = data / "mapping.yaml"
    mapping.write_text(yaml.safe_dump(franka_mapping(a)))
    return bags, mapping


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes-mb", default="100,1000", help="bag sizes, MB (comma-separated)")
    p.add_argument("--kind", choices=("mcap", "sqlite3", "ros1"), default="mcap", help="bag storage")
    p.add_argument("--seconds", type=float, default=10.0, help="length of the source trial (s)")
    p.add_argument("--data", type=Path, default=ROOT / "bench" / "_data" / "import")
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        kind, *rest = args.child
        result = child_bare(Path(rest[0])) if kind == "bare" else child_import(Path(rest[0]), Path(rest[1]), Path(rest[2]))
        result["peak_rss_mb"] = peak_rss_mb()
        print(json.dumps(result))
        return
    args.data.mkdir(parents=True, exist_ok=True)
    trial = source_trial(args.data, args.seconds)
    bags, mapping = make_bags(args.data, trial, [float(s) for s in args.sizes_mb.split(",")], args.kind)
    print(f"kpam2-import against rosbags' AnyReader (every message deserialized), {args.kind} bags, one process each")
    print("| bag | messages | bare msg/s | import msg/s | import/bare | peak RSS bare (MB) | peak RSS import (MB) |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for bag in bags:
        out = args.data / f"out_{bag.name}"
        shutil.rmtree(out, ignore_errors=True)
        bare = run_child("bare", str(bag))
        imp = run_child("import", str(bag), str(mapping), str(out))
        ratio = (imp["messages"] / imp["seconds"]) / (bare["messages"] / bare["seconds"])
        rows.append((bag, ratio, imp["peak_rss_mb"]))
        print(f"| {_bag_size(bag) / 1e6:,.0f} MB | {imp['messages']:,} | {bare['messages'] / bare['seconds']:,.0f} | "
              f"{imp['messages'] / imp['seconds']:,.0f} | {ratio:.2f} | {bare['peak_rss_mb']:,.0f} | {imp['peak_rss_mb']:,.0f} |")
        shutil.rmtree(out, ignore_errors=True)
    print(f"ratio import/bare at the largest bag: {rows[-1][1]:.2f} (goal: at least 0.5)")
    print(f"peak memory of the import, largest bag / smallest: {rows[-1][2] / rows[0][2]:.2f} (flat: about 1)")


if __name__ == "__main__":
    main()
