"""Helpers over the one-row-per-trial frame that the summary and the per-task report parts share."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from kpam2_data import se3

#: a table row per task x category x agent (Table I's grouping).
GROUP = ["task", "category", "agent"]


def number(df: pd.DataFrame, column: str) -> pd.Series:
    """A column as floats (NaN where missing: no metrics, or a column no trial has)."""
    return pd.to_numeric(df.get(column, pd.Series(np.nan, index=df.index)), errors="coerce")


def present(df: pd.DataFrame, column: str) -> pd.Series:
    """The non-missing values of a column as floats."""
    return number(df, column).dropna()


def stat(values: pd.Series, fn) -> str:
    """``fn`` of the values with two decimals, ``-`` where there are none."""
    return f"{fn(values.to_numpy()):.2f}" if len(values) else "-"


def pose_columns(df: pd.DataFrame, key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(N, 3) positions and (N, 3, 3) rotations of a flattened metadata pose ``key`` (``key.position.i``,
    ``key.quaternion_xyzw.i``; NaN for a trial without it); None where no trial has it."""
    cols = [f"{key}.position.{i}" for i in range(3)] + [f"{key}.quaternion_xyzw.{i}" for i in range(4)]
    if any(c not in df for c in cols):
        return None
    values = np.column_stack([number(df, c).to_numpy() for c in cols])
    rotations = np.array([se3.quat_to_rot(q) if np.all(np.isfinite(q)) else np.full((3, 3), np.nan)
                          for q in values[:, 3:]]).reshape(-1, 3, 3)
    return values[:, :3], rotations


def per_group(done: pd.DataFrame, row: Callable[[pd.DataFrame], dict]) -> pd.DataFrame:
    """One row per task x category x agent: the group's keys, then ``row(group)``."""
    rows = [{**dict(zip(GROUP, key)), **row(group)} for key, group in done.groupby(GROUP, sort=True)]
    return pd.DataFrame(rows)
