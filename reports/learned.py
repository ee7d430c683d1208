"""Learned agents beside the expert they imitate, on the same seeds and instances.

A trial's instance, grasp, target and detection errors come from its generator (seed, index) before the
agent acts, so two agents' trials of one (seed, index, split) are the same draw: the comparison is made
over the draws both ran. The learned agent's offline action error (``kpam2-train --eval``: teacher-forced
on held-out expert episodes, from its trial metadata) stands beside its closed-loop failure rate, so a
model that cannot fit reads apart from one that fits and drifts.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from kpam2_data.agent_spec import checkpoint_spec
from reports.columns import number
from reports.rates import finished, ratio_text

DRAW = ["seed", "index", "instance.split"]
EXPERT = "kpam2"
OFFLINE = "agent_config.offline_eval.linear_error_mm_s_median"


def _median(values: pd.Series) -> str:
    values = values.dropna()
    return f"{np.median(values):.1f}" if len(values) else "-"


def draw_row(group: pd.DataFrame) -> dict:
    ok = group[group["success"] == True]  # noqa: E712 - True/False objects
    peak = number(ok, "metrics.peak_contact_force_n")
    offline = number(group, OFFLINE).dropna()
    return {"#failure/#trial": ratio_text(int((group["success"] != True).sum()), len(group)),  # noqa: E712
            "median time to success (s)": _median(number(ok, "time_to_insert_s")),
            "median / max peak force of successes (N)": f"{_median(peak)} / {peak.max():.1f}" if peak.notna().any() else "-",
            "offline action error (mm/s, median)": f"{offline.iloc[0]:.1f}" if len(offline) else "-"}


def paired_draws(done: pd.DataFrame, others: pd.DataFrame, base_of):
    """(task, category, agent, its trials, the base agent's trials) on the draws both ran, for each agent of
    ``others``; ``base_of(agent)`` names the agent it is set beside."""
    if "agent_spec" not in done or not all(c in done for c in DRAW):
        return
    for (task, category, agent), mine in others.groupby(["task", "category", "agent"], sort=True):
        base = done[(done["agent"] == base_of(agent)) & (done["task"] == task) & (done["category"] == category)]
        common = mine[DRAW].merge(base[DRAW]).drop_duplicates()
        if len(common):
            yield task, category, agent, mine.merge(common), base.merge(common)


def _pairs(done: pd.DataFrame):
    """(task, category, learned agent, its trials, the expert's trials) on the draws both ran."""
    if "agent_spec" not in done:
        return
    learned = done[done["agent_spec"].astype(str).map(checkpoint_spec).notna()]
    yield from paired_draws(done, learned, lambda agent: EXPERT)


def learned_vs_expert(df: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame] | None:
    """Table I rows of each learned agent and kpam2 on their common draws, and the same per instance; None
    where no learned agent shares a draw with kpam2."""
    rows, per_instance = [], []
    for task, category, agent, mine, theirs in _pairs(finished(df)):
        for name, group in ((agent, mine), (EXPERT, theirs)):
            rows.append({"task": task, "category": category, "learned agent": agent, "agent": name, **draw_row(group)})
            for inst, g in group.groupby("instance.instance_id", sort=True):
                per_instance.append({"task": task, "category": category, "instance": inst, "learned agent": agent,
                                     "agent": EXPERT if name == EXPERT else "learned",
                                     "#failure/#trial": ratio_text(int((g["success"] != True).sum()), len(g))})  # noqa: E712
    if not rows:
        return None
    inst = pd.DataFrame(per_instance).pivot_table(index=["task", "category", "instance", "learned agent"],
                                                  columns="agent", values="#failure/#trial", aggfunc="first")
    inst = inst.reset_index()[["task", "category", "instance", "learned agent", "learned", EXPERT]]
    return pd.DataFrame(rows), inst.rename(columns={"learned": "learned: #failure/#trial", EXPERT: f"{EXPERT}: #failure/#trial"})


def _outcome(trial: pd.Series) -> str:
    return f"success, {trial['duration_s']:.1f} s" if trial["success"] == True else str(trial["reason"])  # noqa: E712


def shared_failures(df: pd.DataFrame) -> tuple[pd.DataFrame, str] | None:
    """The draws that at least half (and at least two) of the learned agents that ran them failed, with what the
    expert did on each, and a line saying how much of the learned failures they hold; None with fewer than two
    learned agents on a common draw. Checkpoints of one recipe that fail the same draws fail on what the data
    does not teach (a rare recovery the expert needed there), not on the luck of a seed."""
    done = finished(df)
    if "agent_spec" not in done or not all(c in done for c in DRAW):
        return None
    learned = done[done["agent_spec"].astype(str).map(checkpoint_spec).notna()]
    key = ["task", "category", *DRAW]
    expert = done[done["agent"] == EXPERT].drop_duplicates(key).set_index(key)
    rows = []
    for draw, group in learned.groupby(key, sort=True):
        group = group.drop_duplicates("agent")  # an agent's second copy of a draw is the same trial
        if len(group) < 2:
            continue
        failed = group[group["success"] != True]  # noqa: E712 - True/False objects
        rows.append({**dict(zip(key, draw)), "instance": group["instance.instance_id"].iloc[0],
                     "failed": len(failed), "ran": len(group),
                     "their reasons": ", ".join(sorted(set(failed["reason"].dropna().astype(str)))) or "-",
                     EXPERT: _outcome(expert.loc[draw]) if draw in expert.index else "-"})
    if not rows:
        return None
    table = pd.DataFrame(rows)
    shared = table[(2 * table["failed"] >= table["ran"]) & (table["failed"] >= 2)]
    line = (f"{len(shared)} of {len(table)} draws that two or more learned agents ran were failed by at least half "
            f"of them; they hold {shared['failed'].sum()} of the {table['failed'].sum()} learned failures")
    shared = shared.sort_values(["failed", "task", "category", "seed", "index"], ascending=[False, True, True, True, True])
    shared = shared.assign(**{"learned agents failed": [f"{f}/{n}" for f, n in zip(shared["failed"], shared["ran"])]})
    return shared[["task", "category", "seed", "index", "instance", "learned agents failed", "their reasons", EXPERT]], line
