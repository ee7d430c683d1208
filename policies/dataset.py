"""A kpam2 LeRobot dataset read for training and for the offline evaluation: its metadata and its float
columns as numpy arrays, read once (LeRobot's own ``LeRobotDataset``, offline)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class DatasetError(Exception):
    """A folder that LeRobot cannot read as a dataset (one line)."""


def load_columns(dataset_dir: Path, repo_id: str):
    """The dataset's metadata and its float columns as numpy arrays, read once."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    try:
        ds = LeRobotDataset(repo_id, root=dataset_dir)
    except Exception as err:  # noqa: BLE001 - LeRobot raises many kinds for a folder that is not a dataset
        raise DatasetError(f"{dataset_dir}: not a readable LeRobot dataset ({type(err).__name__}: {err})".splitlines()[0]) from None
    table = ds.hf_dataset.with_format("numpy")
    keys = [k for k, ft in ds.meta.features.items() if ft["dtype"] == "float32" and len(ft["shape"]) == 1
            and k not in ("timestamp",)]
    columns = {k: np.asarray(table[k], dtype=np.float32) for k in keys}
    return ds.meta, columns, np.asarray(table["episode_index"])
