"""The virtual sensor's source beside each other: an agent on eq. (1) from the joint torques
(``kpam2-record --sensor joint_torque``; an imported trial's ``wrench_source``) and the same agent on the
wrist F/T moved to the keypoint, on the draws both ran (the paper, Sec. III-C: either serves the same
keypoint-space agent). A trial's draws come before the sensor is read, so one seed, index and split is one
instance, grasp, target and detection error for both.
"""

from __future__ import annotations

import pandas as pd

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
