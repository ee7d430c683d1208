"""Peg-hole's report parts: insertion depth and the closest approach to the hole axis, the hole fixture
and the peg as the simulator built them (``kpam2_data.fixture``), and its failure columns."""

from __future__ import annotations

import numpy as np
import pandas as pd

from kpam2_data.fixture import hole_fixture_boxes, peg_solid
from kpam2_data.mcap_format import TrialFileError
from kpam2_data.trial_arrays import TrialArrays
from kpam2_data.trial_metrics import CONTACT_FORCE_N, SURFACE_BAND_M
from reports.columns import GROUP, number, per_group, pose_columns, present, stat
from reports.rates import bin_labels, binned_rates
from reports.tasks import CURVE_SAMPLE, Curve, ReportTask, Solids, contact_columns, fitted_frames, register_report_task

PEG_COLOR = (50, 100, 230)
FIXTURE_COLOR = (205, 75, 75)
PEG_PATH = "world/robot/panda_hand/p_peg_end/peg"
FIXTURE_PATH = "world/p_hole_top/fixture"
TEMPLATE_COLOR = (150, 150, 150)  # the 6-DoF-pose baseline's template, where its fit put it
#: bins (mm) of the hole detection's error along a rectangular opening's short side (the paper: about 3 mm
#: along a USB port's short side and a one-step detection fails).
SHORT_SIDE_BINS_MM = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, np.inf)


def short_side_error_mm(done: pd.DataFrame) -> pd.Series | None:
    """Per trial of a rectangular opening (``instance.shape`` rect), the perceived hole top's distance from
    the true one along the opening's short side (mm, from ``hole_pose`` and ``hole_pose_perceived``; the
    short side is the hole frame's y where ``instance.hole_y`` <= ``instance.hole_x``, else x); NaN for other holes."""
    true, seen = pose_columns(done, "hole_pose"), pose_columns(done, "hole_pose_perceived")
    if true is None or seen is None or "instance.shape" not in done:
        return None
    (p, R), (p_seen, _) = true, seen
    short = np.where((number(done, "instance.hole_y") <= number(done, "instance.hole_x")).to_numpy(), 1, 0)
    axis = R[np.arange(len(done)), :, short]
    error = np.abs(np.einsum("ni,ni->n", axis, p_seen - p)) * 1000.0
    return pd.Series(np.where((done["instance.shape"] == "rect").to_numpy(), error, np.nan), index=done.index)


def _boxes(boxes: list[tuple[np.ndarray, np.ndarray]], color) -> Solids:
    return Solids("box", np.array([size for size, _ in boxes]), np.array([T for _, T in boxes]),
                  np.array([color] * len(boxes)))


def _peg(geometry: dict, color=PEG_COLOR) -> Solids:
    kind, size, T = peg_solid(geometry)
    return Solids(kind, size[None], T[None], np.array([color]))


#: fitted keypoint frame (``reports.tasks.fitted_frames``) -> the template's solids drawn in it
TEMPLATE_SOLIDS = {"world/p_hole_top_fitted": lambda g: _boxes(hole_fixture_boxes(g), TEMPLATE_COLOR),
                   "world/robot/panda_hand/p_peg_end_fitted": lambda g: _peg(g, TEMPLATE_COLOR)}


@register_report_task("peg_hole")
class PegHoleReport(ReportTask):
    scene_paths = (PEG_PATH, FIXTURE_PATH)
    series_paths = ("plots/insertion_depth",)
    contact_title = "Contact and insertion"
    boxplots = (*ReportTask.boxplots,
                ("time_to_insert_s", "s", "Time to insert (successful trials)", "time_to_insert"))
    curve = Curve("depth_curve", "depth_m", "insertion depth (mm)", 1000.0, "Insertion depth over time",
                  "insertion_depth")

    def scene(self, trial: TrialArrays) -> dict[str, Solids]:
        """The instance as built; for an agent that fitted a template (pose_icp), the template where it fitted it."""
        geometry = trial.info.trial.get("instance", {})
        template = (trial.info.trial.get("agent_config") or {}).get("template_geometry")
        fitted = fitted_frames(self.spec, trial.static_frames)
        try:
            solids = {FIXTURE_PATH: _boxes(hole_fixture_boxes(geometry), FIXTURE_COLOR), PEG_PATH: _peg(geometry)}
            for frame in fitted if template else ():
                solids[f"{frame}/template"] = TEMPLATE_SOLIDS[frame](template)
            return solids
        except (KeyError, TypeError) as err:
            raise TrialFileError(f"{trial.info.path}: trial metadata lacks the geometry key {err}") from None

    def object_solids(self, trial: TrialArrays) -> dict[str, Solids]:
        return {"peg": self.scene(trial)[PEG_PATH]}  # drawn in p_peg_end's frame, as the pick's object is

    def series(self, trial: TrialArrays) -> dict[str, tuple[np.ndarray, list[str]]]:
        return {"plots/insertion_depth": (trial.insertion_depth()[:, None], ["insertion depth (m)"])}

    def summary_lines(self, trial: TrialArrays) -> list[str]:
        meta, outcome = trial.info.trial, trial.info.outcome or {}
        lines = [f"- detection error: hole {1e3 * meta.get('hole_detection_error_m', float('nan')):.1f} mm, "
                 f"peg {1e3 * meta.get('peg_detection_error_m', float('nan')):.1f} mm"]
        look = meta.get("look")
        if isinstance(look, dict):
            lines.append(f"- second look: from {look.get('distance_m', float('nan')):.2f} m after "
                         f"{look.get('duration_s', float('nan')):.1f} s of arm motion (the first look's error "
                         f"{1e3 * look.get('first_error_m', float('nan')):.1f} mm)")
        if outcome:
            lines.append(f"- outcome: {outcome.get('detail', '')}, insertion depth "
                         f"{1e3 * float(outcome.get('insertion_depth', float('nan'))):.1f} mm")
        return lines

    def contact_text(self) -> str:
        return (f"{super().contact_text()} Time to insert is the duration of successful trials. The depth plot "
                f"shows a sample of at most {CURVE_SAMPLE} trials (depth of the true peg tip below the true hole top).")

    def contact_table(self, done: pd.DataFrame) -> pd.DataFrame:
        looks = "look.duration_s" in done

        def row(group: pd.DataFrame) -> dict:
            insert = present(group, "time_to_insert_s")
            out = {**contact_columns(group), "successes": len(insert),
                   "time to insert s (median)": stat(insert, np.median),
                   "time to insert s (min-max)": f"{insert.min():.1f}-{insert.max():.1f}" if len(insert) else "-"}
            if looks:  # two-step perception: the second look's arm motion comes before the insertion's clock
                out["second look s (median)"] = stat(present(group, "look.duration_s"), np.median)
            return out

        return per_group(done, row)

    def extra_tables(self, done: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
        """Failure rate by the hole detection's error along a rectangular opening's short side (USB ports)."""
        error = short_side_error_mm(done)
        if error is None or error.isna().all():
            return []
        labels, column = bin_labels(SHORT_SIDE_BINS_MM), "short-side error (mm)"
        return [("Failure rate by the hole detection's error along a rectangular opening's short side",
                 binned_rates(done, error, SHORT_SIDE_BINS_MM, labels, column, [*GROUP, "perception_error_mm"])
                 .rename(columns={"perception_error_mm": "detection error (mm)"}))]

    def failure_text(self) -> str:
        return ("Closest approach: least distance of the true peg tip from the true hole axis over the ticks where "
                f"the tip was at most {SURFACE_BAND_M * 1000:g} mm above the hole top ('-': it never came that low). "
                "Deepest insertion: the true tip's greatest depth below the hole top (negative: it stayed above). "
                "Peak contact force: the greatest norm of the keypoint wrench's force, over the ticks above "
                f"{CONTACT_FORCE_N:g} N ('-': no contact).")

    def failure_columns(self, fails: pd.DataFrame) -> dict[str, pd.Series]:
        return {"closest approach to axis (mm)": (number(fails, "metrics.closest_axis_approach_m") * 1000.0).round(2),
                "deepest insertion (mm)": (number(fails, "metrics.max_insertion_depth_m") * 1000.0).round(1),
                "peak contact force (N)": number(fails, "metrics.peak_contact_force_n").round(1)}
