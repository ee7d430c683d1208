"""The report's figures (matplotlib, Agg backend), each returned as PNG bytes."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from reports.tasks import CURVE_SAMPLE, Curve  # noqa: E402


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _label(key) -> str:
    return " / ".join(str(k) for k in (key if isinstance(key, tuple) else (key,)))


def _interval_bars(rates: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Failure rate and its Wilson interval as matplotlib's (rate, [below; above]) error bars."""
    rate = rates["failure_rate"].to_numpy(float)
    err = np.vstack([rate - rates["wilson_low"].to_numpy(float), rates["wilson_high"].to_numpy(float) - rate])
    return rate, np.clip(err, 0.0, None)


def failure_rate_bars(table_one: pd.DataFrame) -> bytes:
    """Failure rate per category and agent with the 95% Wilson interval."""
    fig, ax = plt.subplots(figsize=(max(4.0, 1.0 + 0.9 * len(table_one)), 3.2))
    x = np.arange(len(table_one))
    rate, err = _interval_bars(table_one)
    colours = [f"C{list(table_one['agent'].unique()).index(a)}" for a in table_one["agent"]]
    ax.bar(x, rate, yerr=err, capsize=4, color=colours)
    ax.set_xticks(x, [f"{c}\n{a}" for c, a in zip(table_one["category"], table_one["agent"])], fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("failure rate")
    ax.set_title("Failure rate per category and agent (95% Wilson interval)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def failure_rate_vs_error(sweep: pd.DataFrame) -> bytes:
    """Failure rate against perception error (mm), one line per task x category x agent."""
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    for key, group in sweep.groupby(["task", "category", "agent"], sort=True):
        group = group.sort_values("perception_error_mm")
        rate, err = _interval_bars(group)
        ax.errorbar(group["perception_error_mm"], rate, yerr=err, marker="o", capsize=4, label=_label(key))
    ax.set_xlabel("perception error (mm)")
    ax.set_ylabel("failure rate")
    ax.set_ylim(-0.02, 1.05)
    ax.set_title("Failure rate vs perception error (95% Wilson interval)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _png(fig)


def boxplot_per_group(df: pd.DataFrame, column: str, ylabel: str, title: str) -> bytes | None:
    """Box plot of one per-trial value per category x agent; None where no trial has it."""
    groups = [(f"{c}\n{a}", g[column].dropna().astype(float).to_numpy())
              for (c, a), g in df.groupby(["category", "agent"], sort=True)]
    groups = [(name, v) for name, v in groups if len(v)]
    if not groups:
        return None
    fig, ax = plt.subplots(figsize=(max(4.0, 1.0 + 0.9 * len(groups)), 3.2))
    ax.boxplot([v for _, v in groups], tick_labels=[n for n, _ in groups])
    ax.tick_params(axis="x", labelsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def curve_sample(df: pd.DataFrame, n: int = CURVE_SAMPLE) -> list:
    """Index labels of up to ``n`` trials: as many from each category x agent, spread over its files."""
    groups = [list(g.index) for _, g in df.groupby(["category", "agent"], sort=True)]
    if not groups:
        return []
    per_group = -(-n // len(groups))
    spread = [[rows[int(i)] for i in np.unique(np.linspace(0, len(rows) - 1, min(per_group, len(rows))).round())]
              for rows in groups]
    interleaved = [rows[i] for i in range(per_group) for rows in spread if i < len(rows)]
    return interleaved[:n]


def curves_over_time(curves: list[tuple[str, bool | None, dict]], curve: Curve) -> bytes:
    """A task's progress (``curve``: insertion depth, erased ink) against time of a sample of trials:
    ``(label, success, cached curve)``."""
    fig, ax = plt.subplots(figsize=(7.0, 3.8))
    for i, (label, success, points) in enumerate(curves):
        style = ":" if success is None else ("-" if success else "--")
        ax.plot(points["t"], np.asarray(points[curve.field]) * curve.scale, style, color=plt.cm.tab20(i % 20), lw=1.3,
                label=label)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(curve.ylabel)
    ax.set_title(f"{curve.title} (solid: success, dashed: failure, dotted: incomplete)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _png(fig)
