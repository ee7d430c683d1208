"""The report's tables, each a DataFrame computed from the one-row-per-trial frame."""

from __future__ import annotations

import pandas as pd

from kpam2_data.tasks import LEGACY_TASK, TaskError, task_spec
from reports.columns import GROUP
from reports.rates import failure_rates, finished, ratio_text, wilson_interval  # noqa: F401  (the tables' names)
from reports.tasks import report_task_or_generic


def table_one(df: pd.DataFrame) -> pd.DataFrame:
    """Table I of the paper: failures per task x category x agent. One whose trials ran at several perception
    errors (a sweep beside a batch) has a row per error, its category labelled with it: ``printed (8 mm)``."""
    done = finished(df)
    if len(done) == 0 or "perception_error_mm" not in done:
        return failure_rates(done, GROUP)
    error = pd.to_numeric(done["perception_error_mm"], errors="coerce")  # None: an imported trial says none
    swept = done.assign(error=error).groupby(GROUP, dropna=False)["error"].transform("nunique") > 1
    labels = done["category"].astype(str) + " (" + error.map(lambda e: "-" if pd.isna(e) else f"{e:g}") + " mm)"
    return failure_rates(done.assign(category=done["category"].where(~swept, labels)), GROUP)


def failure_reasons(df: pd.DataFrame) -> pd.DataFrame:
    """Failure counts by reason per category and agent (other reasons, if any, get their own column)."""
    done = finished(df)
    fails = done[done["success"] != True]  # noqa: E712
    reasons = _reasons_of(set(done["task"].dropna()))
    extra = sorted(set(fails["reason"].dropna()) - set(reasons))
    rows = []
    for key, group in done.groupby(GROUP, sort=True):
        counts = group.loc[group["success"] != True, "reason"].value_counts()  # noqa: E712
        rows.append({**dict(zip(GROUP, key)), "trials": len(group),
                     **{r: int(counts.get(r, 0)) for r in (*reasons, *extra)}})
    return pd.DataFrame(rows, columns=[*GROUP, "trials", *reasons, *extra])


def _reasons_of(tasks: set[str]) -> tuple[str, ...]:
    """The failure reasons of the given tasks, each once, in their specs' order (a task without a spec has none)."""
    reasons: dict[str, None] = {}
    for task in sorted(tasks):
        try:
            reasons.update(dict.fromkeys(task_spec(task).reasons))
        except TaskError:
            pass
    return tuple(reasons)


#: reasons Table II counts as kinematic failures: a planned motion that ended short of its goal, a joint limit.
KINEMATIC_REASONS = ("kinematic_failure", "joint_limit")


def table_two(df: pd.DataFrame) -> pd.DataFrame:
    """Table II of the paper: safety stops and kinematic failures out of the trials, per task, category and
    agent, for every task and category where some agent had either: the 6-DoF-pose baseline beside kpam2."""
    done = finished(df)
    hit = done.loc[done["reason"].isin(["safety_stop", *KINEMATIC_REASONS]), ["task", "category"]].drop_duplicates()
    rows = []
    for key, group in done.merge(hit, on=["task", "category"]).groupby(GROUP, sort=True):
        n = len(group)
        rows.append({**dict(zip(GROUP, key)),
                     "#safety stop/#trial": ratio_text(int((group["reason"] == "safety_stop").sum()), n),
                     "#kinematic failure/#trial": ratio_text(int(group["reason"].isin(KINEMATIC_REASONS).sum()), n),
                     "#failure/#trial": ratio_text(int((group["success"] != True).sum()), n)})  # noqa: E712
    return pd.DataFrame(rows, columns=[*GROUP, "#safety stop/#trial", "#kinematic failure/#trial", "#failure/#trial"])


PICK_COLUMNS = ("#grasp failed/#trial", "#pick or carry blocked/#trial", "#task failure/#picked (rate)", "95% interval")


def pick_then_insert(df: pd.DataFrame) -> pd.DataFrame:
    """Trials that picked their object up first (pick-then-insert, the eraser pick) per task, category and agent:
    the grasp failures and the blocked picks and carries apart (phase ``pick``: no closed loop ran), then the
    task's failures out of the trials whose pick held and reached the start pose."""
    done = finished(df)
    if "config.pick" not in done:
        return pd.DataFrame()
    picks = done[done["config.pick"] == True]  # noqa: E712 - True/False/None objects
    rows = []
    for key, group in picks.groupby(GROUP, sort=True):
        before = group.get("outcome.phase", pd.Series("", index=group.index)) == "pick"
        grasp = int((before & (group["reason"] == "grasp_failed")).sum())
        held = group[~before]
        k = int((held["success"] != True).sum())  # noqa: E712
        lo, hi = wilson_interval(k, len(held))
        rows.append(dict(zip((*GROUP, *PICK_COLUMNS), (*key, ratio_text(grasp, len(group)),
                     ratio_text(int(before.sum()) - grasp, len(group)), ratio_text(k, len(held)),
                     f"{lo:.0%} - {hi:.0%}" if len(held) else "-"))))
    return pd.DataFrame(rows, columns=[*GROUP, *PICK_COLUMNS])


def _display(rates: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    return rates[[*by, "#failure/#trial (rate)", "95% interval"]]


def per_instance(df: pd.DataFrame) -> pd.DataFrame:
    by = ["category", "instance.instance_id", "instance.split", "agent"]
    return _display(failure_rates(df.assign(**{"instance.split": df["instance.split"].fillna("-")}), by), by)


def per_split(df: pd.DataFrame) -> pd.DataFrame | None:
    """Train vs heldout instances per category and agent; None where no trial says its split."""
    if df["instance.split"].isna().all():
        return None
    by = ["category", "agent", "instance.split"]
    return _display(failure_rates(df[df["instance.split"].notna()], by), by)


def error_sweep(df: pd.DataFrame) -> pd.DataFrame | None:
    """Failure rate per perception error, where some task x category x agent spans several errors."""
    done = finished(df)
    spans = done.groupby(GROUP)["perception_error_mm"].nunique()
    swept = spans[spans > 1].index
    if len(swept) == 0:
        return None
    keep = done.set_index(GROUP).index.isin(swept)
    return failure_rates(done[keep], [*GROUP, "perception_error_mm"])


def contact_summary(df: pd.DataFrame, task: str = LEGACY_TASK) -> pd.DataFrame:
    """The task's contact table (``reports.tasks``) over its finished trials, per category and agent."""
    done = finished(df)
    return report_task_or_generic(task).contact_table(done[done["task"] == task] if "task" in done else done)


def last_phase(df: pd.DataFrame) -> pd.Series:
    """The agent's phase when each trial ended: the outcome's ``phase`` where the file has one, else
    the last /agent/phase message (``metrics.last_phase``); None where neither says."""
    missing = pd.Series(None, index=df.index, dtype=object)
    phase = df.get("outcome.phase", missing).astype(object)
    phase = phase.where(phase.notna() & (phase != ""), df.get("metrics.last_phase", missing)).astype(object)
    return phase.where(phase.notna(), None)


def failed_trials(df: pd.DataFrame, task: str = LEGACY_TASK) -> pd.DataFrame:
    """One row per failed trial of ``task`` (incomplete ones are not failures): where it ended, then its
    task's columns (``reports.tasks``: for peg-hole how close it came, lengths in mm, force in N); ``file``
    as in ``df``. A frame without a ``task`` column is all ``task``'s."""
    fails = df[(df["status"] == "failed") & (df["task"] == task if "task" in df else True)]
    table = pd.DataFrame({
        "file": fails["file"], "category": fails["category"], "instance": fails["instance.instance_id"],
        "agent": fails["agent"], "split": fails["instance.split"], "last phase": last_phase(fails),
        "reason": fails["reason"], **report_task_or_generic(task).failure_columns(fails)})
    return table.sort_values(["category", "agent", "file"], kind="stable").reset_index(drop=True)


def failures_by_phase(df: pd.DataFrame) -> pd.DataFrame:
    """Failed trials counted by (category, agent, last phase, reason), the most common first: phases are
    the agent's own, so one agent's are never counted with another's."""
    fails = df[df["status"] == "failed"]
    keys = pd.DataFrame({"category": fails["category"], "agent": fails["agent"],
                         "last phase": last_phase(fails).fillna("-"), "reason": fails["reason"].fillna("-")})
    counts = keys.value_counts(dropna=False).rename("failures").reset_index()
    order = ["failures", "category", "agent", "last phase", "reason"]
    return counts.sort_values(order, ascending=[False, True, True, True, True], kind="stable").reset_index(drop=True)
