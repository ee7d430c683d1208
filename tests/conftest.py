"""Shared test helpers.

Tests that need a trial that succeeds (or fails) ask the trial judge for one instead of hard-coding a
seed: the ``record_first`` fixture records trial 0 of successive seeds until a file has the wanted status, so
retuning an agent never breaks a test that is not about the agent.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest

from kpam2_data.mcap_format import read_trial_info
from recorders.cli import main as record_main


def _record_first(out: Path, status: str, args: list[str], seeds=range(40)) -> Path:
    """Record ``kpam2-record ARGS --trials 1 --seed S`` for S in ``seeds`` into a scratch folder until
    the file's outcome is ``status`` ("success" or "failed"); move that file into ``out`` and return
    its path there. The seeds that gave another outcome leave nothing behind."""
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as scratch:
        for seed in seeds:
            folder = Path(scratch) / str(seed)
            assert record_main([*args, "--trials", "1", "--seed", str(seed), "--quiet", "--no-table",
                                "--out", str(folder)]) == 0
            (path,) = folder.glob("*.mcap")
            if read_trial_info(path).status == status:
                return Path(shutil.move(str(path), out / path.name))
    raise AssertionError(f"no seed in {seeds} gave a {status} trial for {' '.join(args)}")


@pytest.fixture(scope="session")
def record_first():
    """``record_first(out, status, args, seeds=range(40)) -> Path`` (see ``_record_first``)."""
    return _record_first


@pytest.fixture(scope="session")
def wiping_trials(tmp_path_factory, record_first) -> dict[str, Path]:
    """A kpam2 wiping trial that succeeds (the wiping phase ran, 25 s at most) and one that fails (3 s: the
    felt has pressed only briefly or not at all), as the judge says."""
    out = tmp_path_factory.mktemp("wiping")
    wiping = ["--task", "wiping", "--category", "erasers", "--agent", "kpam2"]
    # one folder each: the same seed may give both, under one name
    return {"success": record_first(out / "success", "success", [*wiping, "--time-limit", "25"]),
            "failed": record_first(out / "failed", "failed", [*wiping, "--time-limit", "3"])}
