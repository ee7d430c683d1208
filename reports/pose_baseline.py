"""The 6-DoF-pose baseline on its template's own instance against the others (paper Table II's argument):
it plans for one instance of each category, whatever it meets, so it should succeed on that instance and
fail where the geometry differs; kpam2, planning in keypoints, should not care. An agent's template is in
its trial metadata (``agent_config.template_geometry``, the geometry dict of an instance,
``kpam2_data.fixture.peg_hole_geometry``); the instance it is the template of is the trial's ``instance``
with the same shape, peg cross-section, peg length and hole depth.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from reports.columns import GROUP, number
from reports.rates import binned_rates, finished

TEMPLATE = "agent_config.template_geometry"
MATCH = ("peg_d", "peg_x", "peg_y", "peg_length", "depth")  # what makes an instance the template's (metres)
TOLERANCE = 1e-6  # m


def on_template_instance(done: pd.DataFrame, geometry: dict) -> pd.Series:
    """Whether each trial's instance is the template's own (its shape, and every MATCH value it has)."""
    same = done.get("instance.shape", pd.Series(None, index=done.index)) == geometry["shape"]
    for key in MATCH:
        if key in geometry:
            same &= (number(done, f"instance.{key}") - geometry[key]).abs() < TOLERANCE
    return same


def template_vs_others(df: pd.DataFrame) -> pd.DataFrame | None:
    """Failure rates of every agent of a category where a pose agent ran, on the pose template's own instance
    and on the others; None where no trial is on a pose template's own instance. The template is the first
    pose trial's of the category."""
    done = finished(df)
    shape = f"{TEMPLATE}.shape"
    if shape not in done:
        return None
    cols = [c for c in done.columns if c.startswith(f"{TEMPLATE}.")]
    parts = []
    for _, group in done.groupby(["task", "category"], sort=True):
        posed = group.dropna(subset=[shape])
        if not len(posed):
            continue
        geometry = {c[len(TEMPLATE) + 1:]: v for c, v in posed.iloc[0][cols].items() if pd.notna(v)}
        own = on_template_instance(group, geometry)
        if own.any():  # held-out instances alone say nothing of the template's own
            parts.append(group.assign(_other=np.where(own, 0.0, 1.0)))
    if not parts:
        return None
    both = pd.concat(parts)
    return binned_rates(both, both["_other"], (-0.5, 0.5, 1.5), ["the template's", "the others"], "instance", GROUP)
