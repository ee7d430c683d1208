"""One trial into one MCAP file, whatever runs it: the local batch (``recorders.cli``, in this process or a
pool's) and the Ray backend's tasks (``recorders.ray_backend``).
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path


def run_one(config, instances, seed: int, index: int, path: str) -> dict:
    """One trial into one file. Never raises: a broken trial is reported and its file marked. The result
    says where and when it ran (``ran_on``: host, pid, node_id for the Ray backend to fill; ``started``, the
    Unix time the trial began, and its ``wall_s`` and ``cpu_s``, the worker's CPU seconds in it), for the batch
    log; none of it goes into the file, whose bytes depend on the config and seed only."""
    ran_on = {"host": socket.gethostname(), "node_id": None, "pid": os.getpid(), "started": time.time()}
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        return _run_one(config, instances, seed, index, path, ran_on)
    finally:
        ran_on.update(wall_s=time.perf_counter() - wall, cpu_s=time.process_time() - cpu)


def _run_one(config, instances, seed: int, index: int, path: str, ran_on: dict) -> dict:
    from kpam2_data import __version__
    from kpam2_data.tasks import task_spec
    from recorders.mcap_recorder import McapRecorder
    from recorders.episode import run_trial

    recorder = McapRecorder(Path(path), {"package_version": __version__})
    try:
        result = run_trial(config, instances, seed, index, recorder)
    except Exception as err:  # a trial that breaks must not take the batch with it
        detail = f"{type(err).__name__}: {err}".splitlines()[0]
        if recorder.writer is not None:
            recorder.finish({"success": False, "reason": "sim_fault", task_spec(config.task).progress: 0.0,
                             "duration": 0.0, "detail": detail})
            return {"index": index, "success": False, "reason": "sim_fault", "detail": detail, "ran_on": ran_on}
        return {"index": index, "success": False, "reason": "setup_error", "detail": detail, "ran_on": ran_on}
    return {"index": index, **result, "ran_on": ran_on}
