"""Helpers over the one-row-per-trial frame that the summary and the per-task report parts share."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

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


def per_group(done: pd.DataFrame, row: Callable[[pd.DataFrame], dict]) -> pd.DataFrame:
    """One row per task x category x agent: the group's keys, then ``row(group)``."""
    rows = [{**dict(zip(GROUP, key)), **row(group)} for key, group in done.groupby(GROUP, sort=True)]
    return pd.DataFrame(rows)
