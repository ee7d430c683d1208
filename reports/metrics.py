"""Per-trial metrics that need the messages, computed once per file and cached beside it.

The cache ``<file>.metrics.json`` holds the file's size and mtime_ns and ``METRICS_VERSION``; any
change of those recomputes it. It is written atomically (temporary file + ``os.replace``), and a
cache that cannot be parsed is simply recomputed. A folder that cannot be written only loses the cache.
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

#: |force| of the keypoint wrench above which the peg is "in contact" (N). The tared virtual sensor
#: reads up to ~0.6 N in free motion (sensor noise and dynamics), contacts push 2-10 N.
CONTACT_FORCE_N = 1.0
#: height of the true peg tip above the true hole top (m) up to which a tick counts for the closest
#: approach to the hole axis: the tip at the fixture's surface or below it. Far above the fixture the
#: tip's distance to the axis says nothing about the search (it passes over the axis on the way down).
#: 3 mm: a peg tilted to search rests on the plate with its tip centre 1-3 mm up (radius x sin(tilt)).
SURFACE_BAND_M = 0.003
#: bump when the metrics change: every cache is recomputed.
METRICS_VERSION = 3
CACHE_SUFFIX = ".metrics.json"
#: points kept of the insertion-depth curve (for the depth-over-time plot without decoding again).
DEPTH_CURVE_POINTS = 200


def contact_metrics(arrays: TrialArrays) -> dict:
    """Contact force, contact time, insertion depth, the closest approach to the hole axis at the
    fixture's surface and the agent's last phase of one decoded trial (SI units)."""
    force = np.linalg.norm(arrays.wrench_keypoint[:, :3], axis=1)
    contact = force > CONTACT_FORCE_N
    dt = float(np.median(np.diff(arrays.t))) if len(arrays.t) > 1 else 0.0
    depth = arrays.insertion_depth()
    step = max(1, int(np.ceil(len(depth) / DEPTH_CURVE_POINTS)))
    in_contact = force[contact]
    return {
        "ticks": int(len(arrays.t)),
        "contact_threshold_n": CONTACT_FORCE_N,
        "peak_contact_force_n": float(in_contact.max()) if in_contact.size else None,
        "mean_contact_force_n": float(in_contact.mean()) if in_contact.size else None,
        "contact_time_s": float(contact.sum() * dt),
        "first_contact_s": float(arrays.t[np.argmax(contact)]) if contact.any() else None,
        "max_insertion_depth_m": float(depth.max()),
        "final_insertion_depth_m": float(depth[-1]),
        "closest_axis_approach_m": closest_axis_approach(arrays.tip_in_hole()),
        "last_phase": arrays.phases[-1][1] if arrays.phases else None,
        "depth_curve": {"t": arrays.t[::step].round(4).tolist(), "depth_m": depth[::step].round(6).tolist()},
    }


def closest_axis_approach(tip_in_hole: np.ndarray) -> float | None:
    """Least lateral distance (m) of the tip from the hole axis, ``hypot(x, y)`` in ``p_hole_top``,
    over the ticks where the tip is at most ``SURFACE_BAND_M`` above the hole top; None if it never was."""
    low = tip_in_hole[:, 2] <= SURFACE_BAND_M
    if not low.any():
        return None
    return float(np.hypot(tip_in_hole[low, 0], tip_in_hole[low, 1]).min())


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
