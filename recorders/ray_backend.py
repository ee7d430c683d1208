"""``kpam2-record --backend ray``: the trials of a batch as Ray tasks, one task per trial.

A worker need not share the driver's disk: each task records its trial into a temporary file on its
own node and returns the finished MCAP bytes; the driver writes them into ``--out`` as ``<name>.part``
and renames that to ``<name>``, as the local pool's recorder does. So a finished trial is a whole file
or nothing, a killed driver or node loses only the trials that were running, and re-running the same
command resumes. The bytes are those the local pool writes: trial ``i`` draws from (seed, i) wherever
it runs, and nothing in a file depends on its path or the machine.

When the driver dies, Ray ends its job's tasks (the local pool's workers do the same, ``_exit_with_parent``).
"""

from __future__ import annotations

import logging
import os
import socket
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path


class RayBackendError(Exception):
    """Ray missing, an address that cannot be reached: one line for the user."""


@dataclass(frozen=True)
class RayConfig:
    address: str | None = None  # None: start a local instance; "auto": the running cluster; HOST:PORT
    num_cpus: int = 1  # CPUs of a local instance (a cluster has its own)
    connect_timeout_s: float = 5.0  # ray.init waits minutes on a dead address: probe it first


def check(config: RayConfig) -> None:
    """Ray is importable and the cluster's address answers; every problem is a RayBackendError."""
    try:
        import ray  # noqa: F401
    except ImportError:
        raise RayBackendError("--backend ray needs Ray: pip install -e '.[ray]'") from None
    if config.address is None:
        return
    host, port = cluster_address(config.address)
    try:
        socket.create_connection((host, port), timeout=config.connect_timeout_s).close()
    except OSError as err:
        raise RayBackendError(f"--address {config.address}: no Ray cluster answers at {host}:{port} "
                              f"({err.strerror or type(err).__name__})") from None


def cluster_address(address: str) -> tuple[str, int]:
    """``auto`` (RAY_ADDRESS, else the cluster last started here with ``ray start``), ``HOST:PORT`` or
    ``ray://HOST:PORT`` as (host, port)."""
    text = address.removeprefix("ray://")
    if text == "auto":
        text = _auto_address()
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayBackendError(f"--address {address}: expected auto or HOST:PORT")
    return host.strip("[]"), int(port)


def _auto_address() -> str:
    from ray._private import services  # how ray.init resolves "auto"; private, hence the guard

    try:
        found = services.canonicalize_bootstrap_address("auto")
    except Exception:  # noqa: BLE001 - Ray raises ConnectionError and others for "nothing running"
        found = None
    if not found:
        raise RayBackendError("--address auto: no running Ray cluster found "
                              "(start one with 'ray start --head' or set RAY_ADDRESS)")
    return found


def connect(config: RayConfig) -> bool:
    """Connect to the cluster or start a local instance; True when this call did (and so should shut
    it down). A process already connected (a program calling ``record``) keeps its connection."""
    import ray

    if ray.is_initialized():
        return False
    quiet = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # Ray's notice about accelerator env vars
            if config.address is None:
                ray.init(address="local", num_cpus=config.num_cpus, **quiet)
            else:
                ray.init(address=config.address, **quiet)
    except Exception as err:  # noqa: BLE001 - ray.init raises many kinds; the user needs one line
        where = config.address or "a local instance"
        raise RayBackendError(f"cannot start Ray ({where}): {type(err).__name__}: {err}".splitlines()[0]) from None
    return True


def record_trial(config, instances, seed: int, index: int, name: str) -> tuple[dict, bytes | None]:
    """The Ray task: one trial into a temporary file on the worker's node; its result (with ``ran_on``:
    the node's host and Ray id, the worker's pid) and the finished file's bytes (None when the trial never
    started, as the local pool then leaves no file)."""
    import ray

    from recorders.trial_file import run_one

    with tempfile.TemporaryDirectory(prefix="kpam2-ray-") as tmp:
        path = Path(tmp) / name
        result = run_one(config, instances, seed, index, str(path))
        result["ran_on"]["node_id"] = ray.get_runtime_context().get_node_id()
        return result, (path.read_bytes() if path.exists() else None)


def write_atomic(path: Path, data: bytes) -> None:
    from kpam2_data.mcap_format import part_path

    part = part_path(path)
    part.write_bytes(data)
    os.replace(part, path)


def run_batch(config: RayConfig, jobs: list, instances, seed: int, done) -> list[dict]:
    """Run ``jobs`` (index, trial config, final path) as Ray tasks; write each finished file as it comes
    back and call ``done(path, result)``. Returns the trials' results, in the order they finished. A task
    whose node dies is rerun elsewhere (Ray's default retries of system failures)."""
    import ray

    started = connect(config)
    try:
        task = ray.remote(num_cpus=1)(record_trial)
        shared = ray.put(instances)
        pending = {task.remote(cfg, shared, seed, i, path.name): (i, path) for i, cfg, path in jobs}
        results = []
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            index, path = pending.pop(ref)
            results.append(_collect(ray, ref, index, path))
            done(path, results[-1])
        return results
    finally:
        if started:
            ray.shutdown()


def _collect(ray, ref, index: int, path: Path) -> dict:
    try:
        result, data = ray.get(ref)
    except ray.exceptions.RayError as err:  # the task's node or worker died past Ray's retries
        return {"index": index, "success": False, "reason": "worker_lost",
                "detail": f"{type(err).__name__}: {err}".splitlines()[0]}
    if data is not None:
        write_atomic(path, data)
    return result
