"""Shared test helpers.

Tests that need a trial that succeeds (or fails) ask the trial judge for one instead of hard-coding a
seed: the ``record_first`` fixture records trial 0 of successive seeds until a file has the wanted status, so
retuning an agent never breaks a test that is not about the agent.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from kpam2_data.mcap_format import read_trial_info
from recorders.cli import main as record_main


#: session fixtures recorded once per test process: under pytest-xdist (``addopts``), the tests that use one
#: run in one worker, in the group named here, so it is recorded once
SHARED_FIXTURE_GROUPS = {"printed_successes": "printed_successes", "ray_batch": "ray", "wiping_trials": "wiping_trials"}


@pytest.hookimpl(tryfirst=True)  # before any hook that reads the marks
def pytest_collection_modifyitems(config, items):
    """Each test's xdist group (``--dist loadgroup``): its own ``xdist_group`` mark, else the group of the
    shared session fixture it uses, else its module (so a module-scoped fixture is made once too)."""
    for item in items:
        if item.get_closest_marker("xdist_group"):
            continue
        group = next((g for name, g in SHARED_FIXTURE_GROUPS.items() if name in item.fixturenames), item.module.__name__)
        item.add_marker(pytest.mark.xdist_group(group))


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


def _stock_lerobot_train(repo_id: str, root: Path, out: Path) -> Path:
    """Two steps of a small ACT with LeRobot's own ``lerobot-train`` on a dataset; the checkpoint's folder."""
    exe = Path(sys.executable).with_name("lerobot-train")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
    cmd = [str(exe), f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", "--policy.type=act",
           "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", "--steps=2", "--batch_size=4",
           "--num_workers=0", "--policy.dim_model=64", "--policy.n_encoder_layers=1", "--policy.chunk_size=10",
           "--policy.n_action_steps=10", "--save_freq=2", f"--output_dir={out}"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    model = out / "checkpoints" / "last" / "pretrained_model"
    assert (model / "model.safetensors").is_file()
    return model


@pytest.fixture
def stock_lerobot_train():
    """``stock_lerobot_train(repo_id, root, out) -> pretrained_model folder`` (see ``_stock_lerobot_train``)."""
    return _stock_lerobot_train


@pytest.fixture(scope="session")
def printed_successes(tmp_path_factory, record_first) -> list[Path]:
    """Three different successful kpam2 trials on printed training instances (recorded once, shared by
    the imitation tests: copy them before changing anything)."""
    out = tmp_path_factory.mktemp("printed_successes")
    args = ["--category", "printed", "--agent", "kpam2", "--split", "train"]
    seeds = iter(range(60))  # whichever seeds the judge passes
    return [record_first(out, "success", args, seeds=seeds) for _ in range(3)]


@pytest.fixture(scope="session")
def wiping_trials(tmp_path_factory, record_first) -> dict[str, Path]:
    """A kpam2 wiping trial that succeeds (the wiping phase ran, 25 s at most) and one that fails (3 s: the
    felt has pressed only briefly or not at all), as the judge says."""
    out = tmp_path_factory.mktemp("wiping")
    wiping = ["--task", "wiping", "--category", "erasers", "--agent", "kpam2"]
    # one folder each: the same seed may give both, under one name
    return {"success": record_first(out / "success", "success", [*wiping, "--time-limit", "25"]),
            "failed": record_first(out / "failed", "failed", [*wiping, "--time-limit", "3"])}


#: the Ray tests' batch: short open-loop trials, 4 of them
RAY_BATCH = ["--task", "peg_hole", "--category", "printed", "--agent", "open_loop", "--time-limit", "1.5", "--seed", "5",
             "--trials", "4", "--quiet", "--no-table"]


def trial_files(out: Path) -> dict[str, bytes]:
    """Name -> bytes of the trial files in ``out`` (and of any ``.part`` left there)."""
    return {f.name: f.read_bytes() for f in sorted(out.iterdir()) if f.name.endswith((".mcap", ".part"))}


@dataclass(frozen=True)
class RayBatch:
    args: list[str]
    local_files: dict[str, bytes]  # what the local pool writes for ``args``


@pytest.fixture(scope="session")
def ray_batch(tmp_path_factory) -> RayBatch:
    """``RAY_BATCH`` recorded once by the local pool (2 workers): the bytes every Ray run must write."""
    out = tmp_path_factory.mktemp("ray_batch_local")
    assert record_main([*RAY_BATCH, "--workers", "2", "--out", str(out)]) == 0
    return RayBatch(RAY_BATCH, trial_files(out))
