"""``kpam2-report``: tables and plots of every trial file under some folders.

Outcomes and parameters come from each file's metadata and summary (``read_trial_info``); only the
contact metrics decode messages, once per file (``reports.metrics`` caches them beside it).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from kpam2_data.mcap_format import TrialInfo
from kpam2_data.tasks import LEGACY_TASK
from reports import plots, summary
from reports.collect import Unreadable, find_trial_files, read_infos
from reports.learned import learned_vs_expert, shared_failures
from reports.pose_baseline import template_vs_others
from reports.sensing import wrench_frames, wrist_vs_joint_torque
from reports.metrics import metrics_for
from reports.render import Section, write_html, write_markdown
from reports.tasks import ReportTask, report_task_or_generic
from reports.trials_table import trial_row, trials_frame, write_tables

TITLE = "kpam2 trial report"


class NoTrials(Exception):
    """Not one trial could be read (the message says where it looked)."""


@dataclass
class ReportResult:
    trials: int
    incomplete: int
    unreadable: int
    metrics_computed: int  # files decoded this run (the others came from the cache)
    out: Path


def build_report(roots: Iterable[str | os.PathLike], out: Path, workers: int = 1, progress: bool = True) -> ReportResult:
    roots = list(roots)
    files = find_trial_files(roots)
    infos, unreadable = _tabulable(*read_infos(files))
    if not infos:
        where = ", ".join(map(str, roots))
        raise NoTrials(f"no readable trial among {len(files)} trial file(s) under {where}")
    metrics, computed = metrics_for([i.path for i in infos], workers=workers, progress=progress,
                                    outcomes={i.path: i.outcome for i in infos})
    df = trials_frame(infos, metrics)
    out.mkdir(parents=True, exist_ok=True)
    write_tables(df, out)
    sections = report_sections(df, infos, unreadable, metrics)
    write_markdown(TITLE, sections, out)
    write_html(TITLE, sections, out)
    return ReportResult(trials=len(infos), incomplete=int((df["status"] == "incomplete").sum()),
                        unreadable=len(unreadable), metrics_computed=computed, out=out)


def _tabulable(infos: list[TrialInfo], unreadable: list[Unreadable]) -> tuple[list[TrialInfo], list[Unreadable]]:
    """Infos whose metadata make a table row; one whose fields have the wrong shape (a damaged file whose
    JSON still parses) is listed as unreadable instead."""
    keep = []
    for info in infos:
        try:
            trial_row(info, None)
        except (AttributeError, TypeError, KeyError, ValueError) as err:
            unreadable.append(Unreadable(info.path, f"{info.path}: malformed trial metadata ({type(err).__name__}: {err})"))
        else:
            keep.append(info)
    return keep, unreadable


def report_sections(df: pd.DataFrame, infos: list[TrialInfo], unreadable: list[Unreadable],
                    metrics: dict[Path, dict]) -> list[Section]:
    one = summary.table_one(df)
    sections = [overview(df, unreadable), Section(
        "Table I: #failure/#trial (failure rate)",
        "Finished trials per task, category and agent; the interval is the 95% Wilson score interval of the "
        "failure rate. Incomplete trials (no outcome) are not counted. One recorded at several perception errors "
        "(a sweep) has a row per error, its category labelled with the error.",
        tables=[("", one.drop(columns=["failures", "trials", "failure_rate", "wilson_low", "wilson_high"]))],
        figures=[("failure_rate", plots.failure_rate_bars(one))] if len(one) else [])]
    sections.append(Section("Failure reasons", "Failed trials by the outcome's reason.",
                            tables=[("", summary.failure_reasons(df))]))
    two = summary.table_two(df)
    sections.append(Section(
        "Table II: safety stops and kinematic failures",
        "Every agent of each task and category where one hit the force guard (safety_stop) or failed "
        "kinematically (kinematic_failure: its planned motion ended short of the goal; or a joint limit), beside "
        "all its failures." if len(two) else "No agent hit a safety stop or failed kinematically.",
        tables=[("", two)] if len(two) else []))
    picks = summary.pick_then_insert(df)
    if len(picks):
        sections.append(Section(
            "Picked from the table first", "Trials that picked their object up from the table first (--pick: the peg "
            "of pick-then-insert, the eraser before wiping): the picks that failed (grasp_failed; or the approach or "
            "the carry was blocked, kinematic_failure: no closed loop ran), and the task's failures out of the picks "
            "that held.",
            tables=[("", picks)]))
    split = summary.per_split(df)
    sections.append(Section(
        "Per instance", "Failure rate per object instance (metadata instance.instance_id) of each category.",
        tables=[("Per instance", summary.per_instance(df))]
        + ([("Train vs heldout instances", split)] if split is not None else [])))
    sweep = summary.error_sweep(df)
    if sweep is not None:
        sections.append(Section(
            "Failure rate vs perception error",
            "Detection error of the keypoints the trial ran with (the second look's where two-step was on).",
            tables=[("", sweep[[*summary.GROUP, "perception_error_mm", "#failure/#trial (rate)", "95% interval"]]
                     .rename(columns={"perception_error_mm": "perception error (mm)"}))],
            figures=[("failure_vs_perception_error", plots.failure_rate_vs_error(sweep))]))
    sections.extend(comparison_sections(df))
    sections.append(failures_section(df))
    sections.extend(contact_sections(df, infos, metrics))
    sections.append(problems_section(df, unreadable))
    return sections


def comparison_sections(df: pd.DataFrame) -> list[Section]:
    """Agents set beside each other on what tells them apart, each where its trials are there: learned agents
    and the expert on the same draws, the two virtual sensors, the pose baseline on its template's instance."""
    sections = []
    learned = learned_vs_expert(df)
    if learned is not None:
        sections.append(Section(
            "Learned agents vs the expert",
            "Each learned agent (lerobot:RUN/STEP; handover:RUN/STEP, kpam2 until its from_phase and the checkpoint "
            "after) beside kpam2 on the trials of the same seed, index and split: the "
            "same instance, grasp, target and detection errors. The offline action error is the checkpoint's, "
            "teacher-forced on held-out expert episodes (kpam2-train --eval): small there and large failures "
            "here means a policy that fits and drifts.",
            tables=[("", learned[0]), ("Per instance", learned[1])]))
    shared = shared_failures(df)
    if shared is not None:
        sections.append(Section(
            "Draws the learned agents fail together",
            f"Every draw (seed, index, split) that at least half of the learned agents that ran it failed, and what "
            f"kpam2 did on it: {shared[1]}. Failures that several checkpoints share are what their data does not "
            f"teach, not a seed's luck.", tables=[("", shared[0])]))
    sensing = wrist_vs_joint_torque(df)
    if sensing is not None:
        sections.append(Section("Wrist F/T vs joint-torque sensing", "The same agent on the virtual sensor from eq. (1) "
                                "(the external joint torques) and from the wrist F/T, on the same draws.",
                                tables=[("", sensing)]))
    frames = wrench_frames(df)
    if frames is not None:
        sections.append(Section(
            "Keypoint wrench vs the raw wrist F/T (Fig. 6)",
            "Over each trial's presses (keypoint force over 3 N): the contact force's moment arm |torque| / |force| "
            "at the raw wrist F/T (tared over the closed loop's first 0.2 s) and at the agent keypoint, the virtual "
            "sensor (median over the presses; then the median and the range across the trials, whose grasps and "
            "objects differ). A contact at the keypoint reads a short arm there whatever the grasp; the wrist reads the "
            "grasp and the tool's length. Last, how far eq. (1) on the external joint torques (tared alike) lies from "
            "the virtual sensor's force.", tables=[("", frames)]))
    pose = template_vs_others(df)
    if pose is not None:
        sections.append(Section(
            "Pose baseline: its template's instance vs the others",
            "Every agent of a category where the 6-DoF-pose baseline ran, on the instance its template is (same "
            "shape, peg cross-section, length and hole depth) and on the other instances (paper Table II: a plan "
            "for one instance fails on the others; keypoints do not).", tables=[("", pose)]))
    return sections


def overview(df: pd.DataFrame, unreadable: list[Unreadable]) -> Section:
    status = df["status"].value_counts()
    text = (f"{len(df) + len(unreadable)} trial file(s): {len(df)} readable trial(s), "
            f"{int(status.get('success', 0))} succeeded, {int(status.get('failed', 0))} failed, "
            f"{int(status.get('incomplete', 0))} incomplete (no outcome), "
            + (f"{int(status['unlabeled'])} unlabeled (imported, no outcome known), " if status.get("unlabeled") else "")
            + f"{len(unreadable)} unreadable. "
            "Every trial is a row of trials.csv / trials.parquet.")
    return Section("Overview", text)


def tasks_present(df: pd.DataFrame) -> list[str]:
    return sorted(set(df["task"].dropna()))


def contact_sections(df: pd.DataFrame, infos: list[TrialInfo], metrics: dict[Path, dict]) -> list[Section]:
    """One section per task: its contact table (``reports.tasks``), box plots and progress curves."""
    stems: set[str] = set()
    sections = []
    for task in tasks_present(df):
        part = df[df["task"] == task]
        section = contact_section(part, [infos[i] for i in part.index], metrics, report_task_or_generic(task))
        for k, (stem, png) in enumerate(section.figures):  # one plots/ folder for every task's figures
            section.figures[k] = (stem if stem not in stems else f"{task}_{stem}", png)
            stems.add(section.figures[k][0])
        sections.append(section)
    return sections


def contact_section(df: pd.DataFrame, infos: list[TrialInfo], metrics: dict[Path, dict], task: ReportTask) -> Section:
    """One task's contact section; ``infos`` are the rows of ``df``, in its order."""
    figures = []
    for column, ylabel, title, stem in task.boxplots:
        if column in df:
            png = plots.boxplot_per_group(summary.finished(df), column, ylabel, title)
            if png is not None:
                figures.append((stem, png))
    curve = task.curve
    if curve is not None:
        have = df[[curve.key in metrics.get(info.path, {}) for info in infos]]
        by_label = dict(zip(df.index, infos))
        curves = [(f"{df.at[i, 'category']}/{df.at[i, 'agent']} s{df.at[i, 'seed']} #{df.at[i, 'index']}",
                   None if pd.isna(df.at[i, "success"]) else bool(df.at[i, "success"]),  # numpy bools are not False
                   metrics[by_label[i].path][curve.key]) for i in plots.curve_sample(have)]
        if curves:
            figures.append((curve.stem, plots.curves_over_time(curves, curve)))
    return Section(task.contact_title, task.contact_text(),
                   tables=[("", task.contact_table(summary.finished(df))), *task.extra_tables(summary.finished(df))],
                   figures=figures)


def failures_section(df: pd.DataFrame) -> Section:
    """Where the failed trials ended: one table of failures per task (its own columns), then the failures
    counted by category, agent, last phase and reason."""
    tasks = tasks_present(df) if "task" in df else [LEGACY_TASK]
    fails = {task: table for task in tasks if not (table := summary.failed_trials(df, task)).empty}
    if not fails:
        return Section("Where failures end", "None: no finished trial failed.")
    files = [f for table in fails.values() for f in table["file"]]
    base, relative = _short_paths(files)
    short = dict(zip(files, relative))
    several = len(fails) > 1
    tables = [(f"Failed trials: {task}" if several else "Failed trials", table.assign(file=table["file"].map(short)))
              for task, table in fails.items()]
    texts = [(task, report_task_or_generic(task).failure_text()) for task in fails]
    text = " ".join([f"Failed trials (incomplete ones are not failures); paths are relative to {base}. Last phase: "
                     "the outcome's phase, else the last /agent/phase message.",
                     *(f"{task}: {t}" if several else t for task, t in texts if t)])
    return Section("Where failures end", text, tables=[
        *tables, ("Failures by category, agent, last phase and reason", summary.failures_by_phase(df))])


def _short_paths(paths: list[str]) -> tuple[str, list[str]]:
    """The folder that holds all the paths, and each path relative to it (the report lists many from
    one runs folder)."""
    if not paths:
        return "", []
    base = os.path.commonpath([os.path.dirname(os.path.abspath(p)) for p in paths])
    return base, [os.path.relpath(os.path.abspath(p), base) for p in paths]


def _without_path(reason: str, path: str) -> str:
    return reason[len(path) + 2:] if reason.startswith(f"{path}: ") else reason


def problems_section(df: pd.DataFrame, unreadable: list[Unreadable]) -> Section:
    incomplete = df[df["status"] == "incomplete"]
    every = [*df["file"], *(str(u.path) for u in unreadable)]
    base, relative = _short_paths(every)
    short = dict(zip(every, relative))
    tables = []
    if len(incomplete):
        tables.append(("Incomplete trials (no outcome record)", pd.DataFrame({
            "file": [short[f] for f in incomplete["file"]],
            "recorded until (s)": incomplete["duration_s"],
            "reason": "no kpam2.outcome record (trial still running, or its writer was killed)"})))
    unlabeled = df[df["status"] == "unlabeled"]
    if len(unlabeled):
        tables.append(("Unlabeled trials (imported; in no rate)", pd.DataFrame({
            "file": [short[f] for f in unlabeled["file"]], "task": unlabeled["task"], "category": unlabeled["category"],
            "agent": unlabeled["agent"], "duration (s)": unlabeled["duration_s"],
            "reason": "no outcome in the import mapping (a CSV, a topic or a flag labels it)"})))
    if "metrics.error" in df:
        broken = df[df["metrics.error"].notna()]
        if len(broken):
            tables.append(("Trials whose messages could not be decoded (no contact metrics)", pd.DataFrame({
                "file": [short[f] for f in broken["file"]],
                "reason": [_without_path(r, f) for f, r in zip(broken["file"], broken["metrics.error"])]})))
    if unreadable:
        tables.append(("Unreadable files", pd.DataFrame({
            "file": [short[str(u.path)] for u in unreadable],
            "reason": [_without_path(u.reason, str(u.path)) for u in unreadable]})))
    text = (f"Paths are relative to {base}."
            if tables else "None: every trial file is readable and has an outcome.")
    return Section("Incomplete trials and unreadable files", text, tables=tables)
