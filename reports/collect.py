"""Find trial files under folders and read their metadata and outcome (no message decoding)."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from kpam2_data.mcap_format import TrialFileError, TrialInfo, read_trial_info
from kpam2_data.mcap_format import find_trial_files as kpam2_find_trial_files
from reports.metrics import CACHE_SUFFIX


@dataclass
class Unreadable:
    path: Path
    reason: str  # the TrialFileError message (one line)


def find_trial_files(roots: Iterable[str | os.PathLike]) -> list[Path]:
    """Every ``*.mcap`` and ``*.mcap.part`` under the folders (recursively; a file given directly counts
    too), sorted, each once. Metrics caches left without their trial file are removed on the way."""
    roots = list(roots)
    for root in map(Path, roots):
        if root.is_dir():
            for dirpath, _dirs, files in os.walk(root):
                _drop_orphan_caches(Path(dirpath), files)
    return sorted(kpam2_find_trial_files(roots))


def _drop_orphan_caches(folder: Path, files: list[str]) -> None:
    """A metrics cache whose trial file is gone (a ``.part`` that finished and was renamed) is removed."""
    names = set(files)
    for f in files:
        if f.endswith(CACHE_SUFFIX) and f[: -len(CACHE_SUFFIX)] not in names:
            try:
                (folder / f).unlink()
            except OSError:
                pass


def read_infos(files: Iterable[Path]) -> tuple[list[TrialInfo], list[Unreadable]]:
    """``read_trial_info`` of each file; the ones it refuses come back with the reason."""
    infos, unreadable = [], []
    for path in files:
        try:
            infos.append(read_trial_info(path))
        except TrialFileError as err:
            unreadable.append(Unreadable(path, str(err)))
        except Exception as err:  # noqa: BLE001 - a damaged file the reader did not foresee is listed, never fatal
            unreadable.append(Unreadable(path, f"{path}: unreadable ({type(err).__name__}: {err})".splitlines()[0]))
    return infos, unreadable
