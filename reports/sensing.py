"""The virtual sensor in the report: its two sources beside each other, an agent on eq. (1) from the joint
torques (``kpam2-record --sensor joint_torque``; an imported trial's ``wrench_source``) and the same agent on
the wrist F/T moved to the keypoint, on the draws both ran (the paper, Sec. III-C: either serves the same
keypoint-space agent; a trial's draws come before the sensor is read, so one seed, index and split is one
instance, grasp, target and detection error for both); and the keypoint wrench against the raw wrist's over
many grasps (the paper's Fig. 6, from ``kpam2_data.trial_metrics.wrench_frame_metrics``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from reports.columns import per_group, present
from reports.learned import draw_row, paired_draws
from reports.rates import finished
from reports.trials_table import JOINT_TORQUE


def wrist_vs_joint_torque(df: pd.DataFrame) -> pd.DataFrame | None:
    """Rows of each joint-torque agent and the same agent on the wrist F/T, on their common draws; None where
    no such pair shares a draw."""
    done = finished(df)
    if "agent" not in done:
        return None
    on_eq1 = done[done["agent"].astype(str).str.endswith(JOINT_TORQUE)]
    rows = []
    for task, category, agent, mine, wrist in paired_draws(done, on_eq1, lambda a: a[:-len(JOINT_TORQUE)]):
        for sensor, group in (("joint torques, eq. (1)", mine), ("wrist F/T", wrist)):
            row = draw_row(group)
            row.pop("offline action error (mm/s, median)")
            rows.append({"task": task, "category": category, "agent": agent[:-len(JOINT_TORQUE)],
                         "virtual sensor": sensor, **row})
    return pd.DataFrame(rows) if rows else None


def _mm_spread(values: pd.Series) -> str:
    """Median (min-max) across trials of a length in m, as mm."""
    if not len(values):
        return "-"
    mm = values.to_numpy() * 1000.0
    return f"{np.median(mm):.1f} ({mm.min():.1f}-{mm.max():.1f})"


def wrench_frames(df: pd.DataFrame) -> pd.DataFrame | None:
    """Per task, category and agent over its trials with presses: the contact force's moment arm at the raw
    wrist F/T and at the agent keypoint (median over each trial's presses; median and range across trials,
    whose grasps differ), and eq. (1)'s force against the virtual sensor's. None where no trial has them."""
    done = finished(df)
    if "metrics.wrist_lever_m" not in done:
        return None

    def row(group: pd.DataFrame) -> dict:
        wrist, keypoint = present(group, "metrics.wrist_lever_m"), present(group, "metrics.keypoint_lever_m")
        force, error = present(group, "metrics.press_force_n"), present(group, "metrics.estimate_force_error_n")
        return {"trials with presses": len(wrist), "press force N (median)": f"{np.median(force):.1f}" if len(force) else "-",
                "moment arm at the wrist F/T mm": _mm_spread(wrist), "moment arm at the keypoint mm": _mm_spread(keypoint),
                "eq. (1) force error N (median)": f"{np.median(error):.2f}" if len(error) else "-"}

    table = per_group(done[done["metrics.wrist_lever_m"].notna()], row)
    return table if len(table) else None
