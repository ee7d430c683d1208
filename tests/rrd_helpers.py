"""Reading Rerun recordings back in the tests, through the rerun CLI that ships with rerun-sdk."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

RERUN = str(Path(sys.executable).with_name("rerun"))
RERUN_ENV = {**os.environ, "CI": "1"}  # the rerun CLI sends no usage analytics on CI


def rrd_chunks(path: Path) -> Counter:
    """Entity path -> rows logged, from ``rerun rrd print``."""
    run = subprocess.run([RERUN, "rrd", "print", str(path)], capture_output=True, text=True, env=RERUN_ENV, timeout=120)
    assert run.returncode == 0, run.stderr
    rows: Counter = Counter()
    for n, entity in re.findall(r"with (\d+) rows .* - (/\S+) - ", run.stdout):
        rows[entity] += int(n)
    return rows


def verify(path: Path) -> None:
    run = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, env=RERUN_ENV, timeout=120)
    assert run.returncode == 0 and "verified without error" in run.stdout + run.stderr, run.stdout + run.stderr


def static_entities(path: Path) -> set[str]:
    """Entity paths with a static chunk (one without timeline columns), from ``rerun rrd print -vv``. Static
    data shadows every temporal row of the same components, so an entity meant to move must have none."""
    run = subprocess.run([RERUN, "rrd", "print", "-vv", str(path)], capture_output=True, text=True, env=RERUN_ENV, timeout=120)
    assert run.returncode == 0, run.stderr
    static = set()
    for block in run.stdout.split("Chunk(")[1:]:
        entity = re.search(r" - (/\S+) - ", block)
        columns = next((line for line in block.splitlines() if "RowId" in line), "")
        if entity and "log_tick" not in columns:
            static.add(entity.group(1))
    return static
