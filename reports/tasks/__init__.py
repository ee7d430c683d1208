"""The per-task parts of ``kpam2-report`` and ``kpam2-replay``, registered by task name and chosen by
the ``task`` of a trial's metadata (``kpam2_data.tasks.task_of``: files from before the task layer name none).

A report task (``ReportTask``) gives, from a decoded trial (``kpam2_data.trial_arrays.TrialArrays``; its
metrics are ``kpam2_data.trial_metrics``, which the recorder computes too), the replay's static
geometry (``scene``) and the geometry that changes over time (``scene_updates``), its time series and
the lines of the replay's summary; and, from the one-row-per-trial frame, its contact table and the
columns of its failed trials. The keypoint frames a replay draws come from the task's spec
(``keypoint_frames``). The base class is what a task without its own module gets: the generic contact
table and nothing else. Importing this package registers the built-in tasks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kpam2_data.registry import register
from kpam2_data.robot import HAND_FRAME
from kpam2_data.tasks import TaskError, TaskSpec, task_spec
from kpam2_data.trial_arrays import TrialArrays
from kpam2_data.trial_metrics import CONTACT_FORCE_N
from reports.columns import per_group, present, stat

#: at most this many trials in a progress-over-time plot.
CURVE_SAMPLE = 12


@dataclass
class Solids:
    """Boxes or cylinders in the frame of an entity path, for the replay to draw."""

    kind: str  # "box" or "cylinder"
    sizes: np.ndarray  # (K, 3) full box sizes, or (K, 2) cylinder radius and length
    poses: np.ndarray  # (K, 4, 4) each solid's centre pose in the entity's frame
    colors: np.ndarray  # (K, 3) RGB 0-255


@dataclass(frozen=True)
class Curve:
    """A progress curve cached in the metrics (``metrics[key] = {"t": [...], field: [...]}``) and plotted
    for a sample of trials."""

    key: str
    field: str
    ylabel: str
    scale: float  # multiply the cached values to show them in ``ylabel``'s unit
    title: str
    stem: str  # figure file stem


def keypoint_frames(spec: TaskSpec, hand: str = HAND_FRAME) -> dict[str, tuple[str, str]]:
    """Entity path -> ``/tf_static`` (parent, child) of the frames a replay draws: the nominal frame, each
    target keypoint (true and perceived) in the world and each tool keypoint (true and perceived) in the
    hand (the trial's hand frame: the Panda's, or an imported robot's tool link)."""
    frames = {"world/nominal": ("world", "nominal")}
    for kp in spec.target_keypoints:
        frames |= {f"world/{kp}": ("world", kp), f"world/{kp}_perceived": ("world", f"{kp}_perceived")}
    for kp in spec.tool_keypoints:
        frames |= {f"world/robot/{hand}/{kp}": (hand, kp), f"world/robot/{hand}/{kp}_perceived": (hand, f"{kp}_perceived")}
    return frames


def fitted_frames(spec: TaskSpec, static: dict[tuple[str, str], np.ndarray]) -> dict[str, tuple[str, str]]:
    """Entity path -> ``/tf_static`` (parent, child) of the keypoints an agent fitted itself
    (``<keypoint>_fitted``: the 6-DoF-pose baseline's template), those the file has."""
    frames = {}
    for kp in spec.target_keypoints:
        frames[f"world/{kp}_fitted"] = ("world", f"{kp}_fitted")
    for kp in spec.tool_keypoints:
        frames[f"world/robot/panda_hand/{kp}_fitted"] = ("panda_hand", f"{kp}_fitted")
        frames[f"world/{kp}_table_fitted"] = ("world", f"{kp}_table_fitted")  # fitted before a pick
    return {path: key for path, key in frames.items() if key in static}


class ReportTask:
    name: str = ""
    scene_paths: tuple[str, ...] = ()  # entity paths of ``scene`` and ``scene_updates``
    series_paths: tuple[str, ...] = ()  # entity paths of ``series``
    contact_title = "Contact"
    boxplots: tuple[tuple[str, str, str, str], ...] = (
        ("metrics.peak_contact_force_n", "N", "Peak contact force per trial", "peak_contact_force"),)
    curve: Curve | None = None

    @property
    def spec(self) -> TaskSpec:
        return task_spec(self.name)

    # --- from a decoded trial (its metrics: kpam2_data.trial_metrics)
    def scene(self, trial: TrialArrays) -> dict[str, Solids]:
        return {}

    def scene_updates(self, trial: TrialArrays, frames: np.ndarray):
        """``(tick index, {path: Solids})`` at the displayed ticks where some geometry changes."""
        return iter(())

    def object_solids(self, trial: TrialArrays) -> dict[str, Solids]:
        """The object a pick trial picks up, in the frame of its first tool keypoint: name -> solids."""
        return {}

    def series(self, trial: TrialArrays) -> dict[str, tuple[np.ndarray, list[str]]]:
        return {}

    def summary_lines(self, trial: TrialArrays) -> list[str]:
        return []

    # --- from the one-row-per-trial frame
    def contact_text(self) -> str:
        return (f"Contact: the norm of the keypoint wrench's force (/keypoint_wrench) above {CONTACT_FORCE_N:g} N. "
                "Peak and mean are over the ticks in contact.")

    def contact_table(self, done: pd.DataFrame) -> pd.DataFrame:
        return per_group(done, contact_columns)

    def extra_tables(self, done: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
        """Tables of the task's own beside its contact table (title, table)."""
        return []

    def failure_text(self) -> str:
        return ""

    def failure_columns(self, fails: pd.DataFrame) -> dict[str, pd.Series]:
        return {}


def contact_columns(group: pd.DataFrame) -> dict:
    """The contact columns every task's table has (peak and mean force in contact, contact time)."""
    peak = present(group, "metrics.peak_contact_force_n")
    return {"trials": len(group), "with contact": len(peak),
            "peak force N (median)": stat(peak, np.median), "peak force N (max)": stat(peak, np.max),
            "mean contact force N (mean)": stat(present(group, "metrics.mean_contact_force_n"), np.mean),
            "contact time s (mean)": stat(present(group, "metrics.contact_time_s"), np.mean)}


_REGISTRY: dict[str, ReportTask] = {}


def register_report_task(name: str):
    """Class decorator: register one instance of a ``ReportTask`` subclass for ``name``."""
    def wrap(cls):
        cls.name = name
        register(_REGISTRY, name, cls(), "report task")
        return cls

    return wrap


def report_task_names() -> list[str]:
    return sorted(_REGISTRY)


def report_task(name: str) -> ReportTask:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise TaskError(f"no report for task '{name}' (known: {', '.join(report_task_names())})") from None


def report_task_or_generic(name: str) -> ReportTask:
    """The task's report parts, or the generic ones for a task without its own."""
    return _REGISTRY.get(name) or ReportTask()


from kpam2_data.registry import import_submodules  # noqa: E402

import_submodules(__name__, __path__)  # every task module here registers itself: adding a task edits no list
