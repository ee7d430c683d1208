"""Per-trial metrics: those the recorder wrote into the outcome (files of this version), else computed
from the messages once per file and cached beside it (older files).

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

from tqdm import tqdm

from kpam2_data.mcap_format import TrialFileError, read_trial_info
from kpam2_data.trial_arrays import NoTicksError, load_trial
from kpam2_data.trial_metrics import METRICS_VERSION, trial_metrics

CACHE_SUFFIX = ".metrics.json"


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
        metrics = trial_metrics(load_trial(path))
    except NoTicksError as err:  # a finished trial that ended before its closed loop has nothing to measure
        try:
            finished = read_trial_info(path).outcome is not None
        except TrialFileError:
            finished = False
        metrics = {} if finished else {"error": str(err)}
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


def recorded_metrics(outcome: dict | None) -> dict | None:
    """The metrics the recorder wrote into the outcome, if they are of this version."""
    metrics = (outcome or {}).get("metrics")
    if not isinstance(metrics, dict) or metrics.get("version") != METRICS_VERSION:
        return None
    return {k: v for k, v in metrics.items() if k != "version"}


def metrics_for(paths: Iterable[Path], workers: int = 1, progress: bool = True,
                outcomes: dict[Path, dict | None] | None = None) -> tuple[dict[Path, dict], int]:
    """Metrics of every file: those the recorder wrote into its outcome (``outcomes``), else the cache,
    else decoded and computed, with a progress bar over the files. Returns ``(path -> metrics, number
    computed)``."""
    paths = list(paths)
    outcomes = outcomes or {}
    result: dict[Path, dict] = {}
    todo = []
    with tqdm(total=len(paths), desc="trial metrics", unit="file", disable=not progress) as bar:
        for path in paths:
            cached = recorded_metrics(outcomes.get(path)) or read_cache(path)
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
