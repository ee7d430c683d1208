"""Per-trial metrics that need the messages, computed once per file and cached beside it.

The cache ``<file>.metrics.json`` holds the file's size and mtime_ns and ``METRICS_VERSION``; any
change of those recomputes it. It is written atomically (temporary file + ``os.replace``), and a
cache that cannot be parsed is simply recomputed. A folder that cannot be written only loses the cache.
The task's own metrics come from its report task (``reports.tasks``).
"""

from __future__ import annotations

import json
import multiprocessing
import os
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from tqdm import tqdm

from kpam2_data.mcap_format import TrialFileError
from kpam2_data.trial_arrays import TrialArrays, load_trial
from reports.tasks import CONTACT_FORCE_N, report_task_or_generic, task_of, tick_period
from reports.tasks.peg_hole import SURFACE_BAND_M, closest_axis_approach  # noqa: F401  (their old home)

#: bump when the metrics change: every cache is recomputed.
METRICS_VERSION = 4
CACHE_SUFFIX = ".metrics.json"


def contact_metrics(arrays: TrialArrays) -> dict:
    """The generic contact metrics of one decoded trial (contact force and time, the agent's last phase),
    merged with its task's own (``reports.tasks``: insertion depth for peg-hole, the normal force while
    wiping, ...); SI units."""
    force = np.linalg.norm(arrays.wrench_keypoint[:, :3], axis=1)
    contact = force > CONTACT_FORCE_N
    in_contact = force[contact]
    generic = {
        "ticks": int(len(arrays.t)),
        "contact_threshold_n": CONTACT_FORCE_N,
        "peak_contact_force_n": float(in_contact.max()) if in_contact.size else None,
        "mean_contact_force_n": float(in_contact.mean()) if in_contact.size else None,
        "contact_time_s": float(contact.sum() * tick_period(arrays.t)),
        "first_contact_s": float(arrays.t[np.argmax(contact)]) if contact.any() else None,
        "last_phase": arrays.phases[-1][1] if arrays.phases else None,
    }
    return generic | report_task_or_generic(task_of(arrays.info.trial)).metrics(arrays)


def cache_path(path: Path) -> Path:
    return Path(str(path) + CACHE_SUFFIX)


def _file_key(path: Path) -> dict:
    st = os.stat(path)
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "metrics_version": METRICS_VERSION}


def read_cache(path: Path) -> dict | None:
    """The cached metrics of ``path`` if the cache is there, parses and matches the file now."""
    try:
        cached = json.loads(cache_path(path).read_text())
        if cached["key"] == _file_key(path):
            return cached["metrics"]
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return None


def _write_cache(path: Path, key: dict, metrics: dict) -> None:
    target = cache_path(path)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps({"key": key, "metrics": metrics}))
        os.replace(tmp, target)
    except OSError:
        tmp.unlink(missing_ok=True)


def compute_metrics(path: Path) -> dict:
    """Decode the file and compute its metrics; cache them. A file whose messages cannot be decoded
    gives ``{"error": <one line>}`` (cached too: the same file fails the same way). A ``.part`` that
    a running recorder renames away meanwhile gives an error and no cache."""
    gone = {"error": f"{path}: gone while the report ran (a trial in progress that finished)"}
    try:
        key = _file_key(path)
    except FileNotFoundError:
        return gone
    try:
        metrics = contact_metrics(load_trial(path))
    except TrialFileError as err:
        metrics = {"error": str(err)}
    except Exception as err:  # noqa: BLE001 - damaged data the decoder did not foresee: listed, never fatal
        metrics = {"error": f"{path}: cannot compute metrics ({type(err).__name__}: {err})".splitlines()[0]}
    try:
        if _file_key(path) == key:  # a file still being written is not cached under a stale key
            _write_cache(path, key, metrics)
    except FileNotFoundError:
        pass
    return metrics


def metrics_for(paths: Iterable[Path], workers: int = 1, progress: bool = True) -> tuple[dict[Path, dict], int]:
    """Metrics of every file (cache or compute), with a progress bar over the files.
    Returns ``(path -> metrics, number computed)``."""
    paths = list(paths)
    result: dict[Path, dict] = {}
    todo = []
    with tqdm(total=len(paths), desc="trial metrics", unit="file", disable=not progress) as bar:
        for path in paths:
            cached = read_cache(path)
            if cached is None:
                todo.append(path)
            else:
                result[path] = cached
                bar.update(1)
        if workers <= 1 or len(todo) <= 1:
            for path in todo:
                result[path] = compute_metrics(path)
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = {pool.submit(compute_metrics, path): path for path in todo}
                for fut in as_completed(futures):
                    result[futures[fut]] = fut.result()
                    bar.update(1)
    return result, len(todo)
