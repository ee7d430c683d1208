"""One row per trial: every metadata parameter, the outcome and the metrics as flat, dotted columns."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from kpam2_data.mcap_format import TrialInfo
from kpam2_data.agent_spec import checkpoint_paths
from kpam2_data.tasks import task_of
from reports.tasks import report_task, report_task_names

#: what an agent's label gains on the virtual sensor from eq. (1) (``agent_label``).
JOINT_TORQUE = " [joint_torque]"
#: columns every frame has, in this order, before the flattened metadata.
LEAD_COLUMNS = ("file", "status", "success", "reason", "task", "category", "agent", "seed", "index",
                "instance.instance_id", "instance.split", "perception_error_mm", "duration_s", "time_to_insert_s")


def flatten(value, prefix: str = "") -> dict:
    """Nested dicts to dotted keys; a list of numbers/strings to ``key.0, key.1, ...``; any other list to
    its JSON text (so every cell is a scalar that csv and parquet both hold)."""
    if isinstance(value, dict):
        out: dict = {}
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(value, (list, tuple)):
        if all(isinstance(v, (int, float, str, bool)) or v is None for v in value):
            return {f"{prefix}.{i}": v for i, v in enumerate(value)}
        return {prefix: json.dumps(value, sort_keys=True)}
    return {prefix: value}


def perception_error_mm(trial: dict) -> float | None:
    """The detection error the trial ran with (mm): the second look's where ``two_step`` was on."""
    perception = (trial.get("config") or {}).get("perception") or {}
    error = perception.get("effective_error", perception.get("error"))
    return None if error is None else round(float(error) * 1000.0, 6)


def _run_step(where: str) -> str:
    """``RUN/STEP`` of ``.../RUN/checkpoints/STEP/pretrained_model`` (two checkpoints of one run are two agents),
    else the path as it is."""
    parts = Path(where).parts
    k = parts.index("checkpoints") if "checkpoints" in parts else -1
    return f"{parts[k - 1]}/{parts[k + 1]}" if 0 < k < len(parts) - 1 else where


def agent_label(trial: dict) -> str:
    """How a table names the agent: its spec, a LeRobot checkpoint by its run folder and checkpoint
    (``lerobot:RUN/STEP`` for ``lerobot:.../RUN/checkpoints/STEP/pretrained_model``), and any
    non-default options, since one agent with other options is another agent."""
    spec = str(trial.get("agent", "?"))
    paths = checkpoint_paths(spec)
    if paths:
        spec = f"{spec.partition(':')[0]}:{','.join(_run_step(p) for p in paths)}"
    options = (trial.get("config") or {}).get("agent_options") or {}
    if options:
        spec += " (" + ", ".join(f"{k}={v}" for k, v in sorted(options.items())) + ")"
    # The same agent on another virtual sensor (eq. 1 on the joint torques, issue 32) is another row of Table I:
    # the comparison the paper's joint-torque claim needs, never a mix of the two.
    sensor = (trial.get("config") or {}).get("sensor") or (trial.get("imported") or {}).get("wrench_source")
    if sensor == "joint_torque":
        spec += JOINT_TORQUE
    # Corrective data is another pipeline: perturbed execution, or another agent run in shadow.
    if trial.get("perturbed"):
        spec += " [perturbed]"
    if trial.get("shadow"):
        spec += f" [shadow {trial['shadow'].get('agent')}]"
    return spec


def trial_row(info: TrialInfo, metrics: dict | None) -> dict:
    outcome = info.outcome or {}
    success = outcome.get("success") if info.outcome is not None else None
    row = {
        "file": str(info.path),
        "status": info.status,
        "success": success,
        "reason": outcome.get("reason", "incomplete" if info.outcome is None else None),
        "perception_error_mm": perception_error_mm(info.trial),
        "duration_s": info.duration,
        "time_to_insert_s": outcome.get("duration") if success is True else None,
    }
    row.update(flatten(info.trial))
    row["task"] = task_of(info.trial)
    config = info.trial.get("config") or {}
    if config.get("pick"):  # pick-then-insert is another pipeline: its own rows
        row["category"] = f"{row.get('category')} (pick)"
    if (config.get("perception") or {}).get("two_step"):  # so is a second, closer look (one look: 5 mm, two: 2 mm)
        row["category"] = f"{row.get('category')} (two-step)"
    row["agent_spec"], row["agent"] = row.get("agent"), agent_label(info.trial)
    # The recorder's metrics are the metrics columns (below), not outcome columns.
    row.update(flatten({k: v for k, v in outcome.items() if k != "metrics"}, "outcome"))
    metrics = dict(metrics or {})
    for curve in _curve_keys():  # the plots' curves stay in the cache, out of the table
        metrics.pop(curve, None)
    row.update(flatten(metrics, "metrics"))
    return row


def _curve_keys() -> set[str]:
    return {c.key for c in (report_task(t).curve for t in report_task_names()) if c is not None}


def trials_frame(infos: list[TrialInfo], metrics: dict[Path, dict]) -> pd.DataFrame:
    rows = [trial_row(info, metrics.get(info.path)) for info in infos]
    df = pd.DataFrame(rows)
    for col in LEAD_COLUMNS:
        if col not in df:
            df[col] = None
    df = df[list(LEAD_COLUMNS) + [c for c in df.columns if c not in LEAD_COLUMNS]]
    return _parquet_safe(df)


def _parquet_safe(df: pd.DataFrame) -> pd.DataFrame:
    """A column whose cells mix types (e.g. numbers in one file, text in another) becomes text."""
    for col in df.columns[df.dtypes == object]:
        kinds = {type(v) for v in df[col] if v is not None and not (isinstance(v, float) and np.isnan(v))}
        if len(kinds) > 1 and not kinds <= {int, float}:
            df[col] = [None if v is None else str(v) for v in df[col]]
    return df


def write_tables(df: pd.DataFrame, out: Path) -> None:
    """``trials.csv`` and ``trials.parquet`` in ``out``."""
    df.to_csv(out / "trials.csv", index=False)
    df.to_parquet(out / "trials.parquet", index=False)
