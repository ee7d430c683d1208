"""``kpam2-record --backend ray`` on a real two-node Ray cluster on this machine: a head node and a second
node, each started with ``ray start`` (1 CPU each). A batch runs on both nodes (the batch log names each
file's node) and writes the local pool's bytes; a node killed while it records a trial loses nothing: Ray
reruns that trial on the other node, and every file is there once.

The nodes share the head's Ray temp dir (Ray 2.50 ignores ``--temp-dir`` on a non-head node: each node
gets its own sockets and logs in the session dir); each node's trials write their temporary files under
its own ``TMPDIR``, which is how the test sees what the second node is running when it kills it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import pytest
import ray

from conftest import trial_files
from recorders import ray_backend
from recorders.cli import main, read_batch_log

pytestmark = pytest.mark.slow
START_TIMEOUT_S = 120
#: Ray's system config for the cluster (the head passes it to every node and driver): the GCS declares a
#: silent node dead after about 3 s, and a driver gives up on a dead node's raylet after 3 s (Ray's
#: defaults: up to a minute each), so the killed node's trial is rerun that much sooner
FAST_NODE_DEATH = {"health_check_period_ms": 1000, "health_check_timeout_ms": 1000, "health_check_failure_threshold": 3,
                   "raylet_rpc_server_reconnect_timeout_s": 3}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Node:
    """One ``ray start --block`` in its own process group (killing the group kills the node), with its
    own ``TMPDIR`` and log."""

    def __init__(self, root: Path, name: str, args: list[str]) -> None:
        self.tmp = root / f"{name}-tmp"
        self.tmp.mkdir()
        self.log = root / f"{name}.log"
        exe = str(Path(sys.executable).with_name("ray"))
        cmd = [exe, "start", *args, "--num-cpus=1", "--block", "--disable-usage-stats",
               f"--dashboard-agent-listen-port={_free_port()}", f"--metrics-export-port={_free_port()}"]
        with self.log.open("w") as log:
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                         env={**os.environ, "TMPDIR": str(self.tmp)})

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(30)

    def running_trials(self) -> list[str]:
        """Names of the trials this node's workers are recording now (``recorders.ray_backend`` writes
        each into a ``kpam2-ray-*`` folder of the worker's temp dir, as ``<name>.part`` until it is done)."""
        return [p.name.removesuffix(".part") for folder in self.tmp.glob("kpam2-ray-*") for p in folder.glob("*.mcap*")]


def _wait(what: str, ready, nodes: list[Node]) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while not ready():
        for node in nodes:
            assert node.alive(), f"{what}: a node exited: {node.log.read_text()[-2000:]}"
        assert time.monotonic() < deadline, f"{what}: not within {START_TIMEOUT_S} s"
        time.sleep(0.2)


@pytest.fixture(scope="module")
def two_nodes():
    """The head node, then a second node once the head's raylet is up (two nodes starting at once would
    pick the same socket names in the shared session dir). This process is the cluster's driver."""
    root = Path(tempfile.mkdtemp(prefix="kpam2-ray2-", dir="/tmp"))  # short: Unix socket paths are limited
    port = _free_port()
    head = Node(root, "head", ["--head", f"--port={port}", f"--temp-dir={root / 'ray'}", "--include-dashboard=false",
                               f"--system-config={json.dumps(FAST_NODE_DEATH)}"])
    nodes = [head]
    try:
        _wait("the head's GCS", lambda: _answers(port), nodes)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # Ray's notice about accelerator env vars
            ray.init(address=f"127.0.0.1:{port}", include_dashboard=False, log_to_driver=False)
        head_id = ray.get_runtime_context().get_node_id()
        second = Node(root, "second", [f"--address={ray.get_runtime_context().gcs_address}"])
        nodes.append(second)
        _wait("the second node", lambda: sum(n["Alive"] for n in ray.nodes()) == 2, nodes)
        (second_id,) = [n["NodeID"] for n in ray.nodes() if n["Alive"] and n["NodeID"] != head_id]
        yield {"head": head, "second": second, "ids": {"head": head_id, "second": second_id}}
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for node in reversed(nodes):
            node.kill()
        shutil.rmtree(root, ignore_errors=True)


def _answers(port: int) -> bool:
    """The head's GCS answers, as kpam2-record's own probe of an ``--address`` finds it."""
    try:
        ray_backend.check(ray_backend.RayConfig(address=f"127.0.0.1:{port}", connect_timeout_s=1.0))
        return True
    except ray_backend.RayBackendError:
        return False


def test_a_batch_runs_on_both_nodes_and_writes_the_local_pools_bytes(two_nodes, ray_batch, tmp_path):
    out = tmp_path / "ray"
    assert main([*ray_batch.args, "--backend", "ray", "--out", str(out)]) == 0  # on this driver's cluster
    assert trial_files(out) == ray_batch.local_files
    log = read_batch_log(out)
    assert sorted(line["file"] for line in log) == sorted(ray_batch.local_files)  # one line per file
    assert {line["node_id"] for line in log} == set(two_nodes["ids"].values()), log  # both nodes ran trials


def test_a_node_killed_mid_trial_loses_nothing(two_nodes, ray_batch, tmp_path, capsys):
    """The second node is killed while it records a trial; the batch finishes with every trial once, the
    killed one rerun on the head. The batch runs in a thread of this process, the driver attached to the
    head: a driver attaches to a raylet of its own machine, and with two here Ray may pick either (a
    driver on the killed node dies with it, as it would on a real cluster)."""
    second = two_nodes["second"]
    out = tmp_path / "ray"
    batch = {}
    thread = threading.Thread(target=lambda: batch.update(code=main([*ray_batch.args, "--backend", "ray",
                                                                     "--out", str(out)])))
    thread.start()
    try:
        deadline = time.monotonic() + 600
        while not second.running_trials():
            assert thread.is_alive(), "the batch ended before the second node ran a trial"
            assert time.monotonic() < deadline, "the second node ran no trial within 600 s"
            time.sleep(0.05)
        interrupted = second.running_trials()
        second.kill()
    finally:
        thread.join(600)
    assert batch.get("code") == 0, batch
    stdout = capsys.readouterr().out
    assert "4 trial(s) run" in stdout and "not run" not in stdout, stdout
    assert trial_files(out) == ray_batch.local_files  # nothing lost, nothing twice, no .part, the same bytes
    log = read_batch_log(out)
    assert sorted(line["file"] for line in log) == sorted(ray_batch.local_files)
    rerun = [line for line in log if line["file"] in interrupted]
    assert rerun and all(line["node_id"] == two_nodes["ids"]["head"] for line in rerun), (interrupted, log)
