"""Training beside another job: two ``kpam2-train`` runs at once against one alone, in one process.

    .venv/bin/python bench/train_beside.py DATASET [--steps 200]

DATASET is a ``kpam2-export`` folder. Three timings of whole runs (start-up included), each printed with
its ratio to the first:
1. one ``kpam2-train`` alone;
2. two at once as ``kpam2-train`` runs them (its OpenMP threads wait passively, ``OMP_WAIT_POLICY=PASSIVE``);
3. two at once with spinning threads (``OMP_WAIT_POLICY=ACTIVE``, what torch does when nothing says).
On a machine with few cores, 3 is many times 2: the spinning threads of one run take the cores the other
needs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _runs(dataset: Path, steps: int, n: int, env: dict, tmp: Path) -> float:
    """Seconds for ``n`` kpam2-train runs started together."""
    exe = Path(sys.executable).with_name("kpam2-train")
    start = time.perf_counter()
    procs = [subprocess.Popen([str(exe), str(dataset), "--steps", str(steps), "--quiet", "--out", str(tmp / f"run{i}")],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(n)]
    codes = [p.wait() for p in procs]
    if any(codes):
        raise SystemExit(f"train_beside: a kpam2-train run failed (exit codes {codes})")
    return time.perf_counter() - start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset", type=Path)
    p.add_argument("--steps", type=int, default=200)
    args = p.parse_args()
    base = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    cases = [("one alone", 1, base), ("two at once (kpam2-train: passive wait)", 2, base),
             ("two at once, spinning threads (OMP_WAIT_POLICY=ACTIVE)", 2, {**base, "OMP_WAIT_POLICY": "ACTIVE"})]
    first = None
    for name, n, env in cases:
        with tempfile.TemporaryDirectory() as tmp:
            seconds = _runs(args.dataset, args.steps, n, env, Path(tmp))
        first = first or seconds
        print(f"{name:58s} {seconds:7.1f} s   x{seconds / first:.2f} of one alone", flush=True)


if __name__ == "__main__":
    main()
