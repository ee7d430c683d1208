"""``kpam2-record --backend ray`` on a real local Ray instance (2 CPUs): the files are the local pool's,
byte for byte; a Ray run killed mid-batch resumes without duplicates; bad input is one line and exit 2."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import ray

from conftest import RAY_BATCH as BATCH, trial_files as _files
from recorders.cli import main, read_batch_log

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    """One local Ray instance for the module. ``main`` in this process runs on it (it keeps a connection
    it did not make); a subprocess reaches it with ``--address``, the address yielded."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # Ray's notice about accelerator env vars
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


@pytest.fixture
def local_files(ray_batch) -> dict[str, bytes]:
    return ray_batch.local_files


def test_ray_batch_is_byte_identical_to_the_local_pool(cluster, local_files, tmp_path):
    out = tmp_path / "ray"
    assert main([*BATCH, "--backend", "ray", "--out", str(out)]) == 0
    assert len(local_files) == 4 and all(name.endswith(".mcap") for name in local_files)
    assert _files(out) == local_files  # same names, same bytes, no .part left
    log = read_batch_log(out)
    assert sorted(line["file"] for line in log) == sorted(local_files)
    assert {line["backend"] for line in log} == {"ray"} and all(line["node_id"] for line in log)


def test_a_killed_ray_run_resumes_without_duplicates(cluster, local_files, tmp_path):
    out = tmp_path / "ray"
    cmd = [sys.executable, "-m", "recorders.cli", *BATCH, "--backend", "ray", "--address", cluster, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # Killed once its first trial is final. The wait ends there, or when the command ends; the deadline
        # only guards against a hung command: on 2 busy cores (the suite beside two batches) the first of
        # these 1.5 s trials took over 120 s.
        deadline = time.monotonic() + 900
        while not list(out.glob("*.mcap")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert list(out.glob("*.mcap")), "no trial finished within 900 s"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = {f.name: f.stat().st_mtime_ns for f in out.glob("*.mcap")}
    assert 0 < len(kept) < 4, "the kill came after the batch"
    _cluster_idles(2)  # Ray ended the dead driver's tasks: they do not run on

    # Rerun with --address unset: the command's own local Ray instance.
    rerun = subprocess.run(cmd[: cmd.index("--address")] + cmd[cmd.index("--address") + 2:] + ["--workers", "2"],
                           capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert f"{4 - len(kept)} trial(s) run" in rerun.stdout and f"{len(kept)} already recorded" in rerun.stdout
    assert _files(out) == local_files  # no duplicates, no .part, the local pool's bytes
    assert {name: (out / name).stat().st_mtime_ns for name in kept} == kept  # finished trials were not redone


def _cluster_idles(cpus: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while ray.available_resources().get("CPU", 0) < cpus:
        assert time.monotonic() < deadline, f"Ray still runs the killed batch's tasks: {ray.available_resources()}"
        time.sleep(0.2)


def test_bad_ray_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    out = tmp_path / "never"
    start = time.monotonic()
    assert main([*BATCH, "--backend", "ray", "--address", "127.0.0.1:1", "--out", str(out)]) == 2
    assert time.monotonic() - start < 30  # ray.init alone waits minutes on a dead address
    capsys.readouterr()
    for args, message in [(["--backend", "ray", "--address", "127.0.0.1:1"], "no Ray cluster answers at 127.0.0.1:1"),
                          (["--backend", "ray", "--address", "nowhere"], "expected auto or HOST:PORT"),
                          (["--address", "auto"], "--address needs --backend ray")]:
        assert main([*BATCH, *args, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err and "Traceback" not in err, err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    assert main([*BATCH, "--backend", "ray", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "needs Ray: pip install -e '.[ray]'" in err and "\n" not in err
    assert not out.exists()
