"""Failure rates and their intervals over the one-row-per-trial frame: the arithmetic every table shares
(the report's summary tables and the task sections' own tables)."""

from __future__ import annotations

import math

import pandas as pd


def wilson_interval(failures: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a failure rate ``failures / trials`` (z = 1.96)."""
    if trials == 0:
        return (math.nan, math.nan)
    p = failures / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    # exact at the ends: rounding would put 0/n's low end a hair below 0 and n/n's high end below 1
    return (0.0 if failures == 0 else max(0.0, centre - half), 1.0 if failures == trials else min(1.0, centre + half))


def finished(df: pd.DataFrame) -> pd.DataFrame:
    """Trials with an outcome (an incomplete or an unlabeled trial is neither a success nor a failure)."""
    return df[~df["status"].isin(("incomplete", "unlabeled"))]


def ratio_text(k: int, n: int) -> str:
    return f"{k}/{n} ({k / n:.0%})" if n else "0/0"


def failure_rates(df: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """#failure/#trial (rate) with its Wilson interval per group of finished trials."""
    rows = []
    done = finished(df)
    for key, group in done.groupby(by, dropna=False, sort=True):
        n = len(group)
        k = int((group["success"] != True).sum())  # noqa: E712 - the column holds True/False objects
        lo, hi = wilson_interval(k, n)
        rows.append({**dict(zip(by, key)), "failures": k, "trials": n, "failure_rate": k / n,
                     "wilson_low": lo, "wilson_high": hi, "#failure/#trial (rate)": ratio_text(k, n),
                     "95% interval": f"{lo:.0%} - {hi:.0%}"})
    return pd.DataFrame(rows, columns=[*by, "failures", "trials", "failure_rate", "wilson_low", "wilson_high",
                                       "#failure/#trial (rate)", "95% interval"])


def bin_labels(edges, joiner: str = "-") -> list[str]:
    """``lo<joiner>hi`` for each pair of neighbouring ``edges`` (``0-3``, ``-6 to -3``, ``6-inf``)."""
    return [f"{lo:g}{joiner}{hi:g}" for lo, hi in zip(edges[:-1], edges[1:])]


def binned_rates(df: pd.DataFrame, values: pd.Series, edges, labels: list[str], column: str,
                 by: list[str]) -> pd.DataFrame:
    """Failure rates per group of ``by`` and bin of ``values`` (``edges``, named ``labels``, in ``column``),
    the bins in their order, not their labels'; a trial without a value is left out."""
    keep = values.notna()
    bins = pd.cut(values[keep], edges, labels=labels, include_lowest=True).astype(str)
    rates = failure_rates(df[keep].assign(**{column: bins}), [*by, column])
    order = rates[column].map({label: i for i, label in enumerate(labels)}).fillna(len(labels))
    rates = rates.assign(_order=order).sort_values([*by, "_order"], kind="stable")
    return rates[[*by, column, "#failure/#trial (rate)", "95% interval"]].reset_index(drop=True)
