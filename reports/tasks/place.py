"""Placing's report parts: the coaster and the mug as the simulator built them (``kpam2_data.mug``), the mug
drawn at its true pose tick by tick (``/task/truth``: it leaves the hand at the release), the bottom's height
above the coaster, and the failure columns."""

from __future__ import annotations

import numpy as np
import pandas as pd

from kpam2_data import se3
from kpam2_data.mcap_format import TrialFileError
from kpam2_data.mug import handle_boxes
from kpam2_data.trial_arrays import TrialArrays
from reports.columns import number
from reports.tasks import ReportTask, Solids, fitted_frames, register_report_task

COASTER_PATH = "world/p_target/coaster"
MUG_BODY_PATH = "world/mug/body"
MUG_HANDLE_PATH = "world/mug/handle"
MUG_COLOR = (230, 215, 190)
COASTER_COLOR = (80, 150, 80)
TEMPLATE_COLOR = (150, 150, 150)  # the 6-DoF-pose baseline's templates, where its fits put them
HAND_BOTTOM_PATH = "world/robot/panda_hand/p_bottom_perceived"  # the carried bottom: the template's, for pose_icp
TARGET_FITTED_PATH = "world/p_target_fitted"


def _geometry(trial: TrialArrays) -> tuple[dict, list]:
    meta = trial.info.trial
    mug, coaster = meta.get("instance"), meta.get("coaster_size")
    if not isinstance(mug, dict) or not isinstance(coaster, list) or len(coaster) != 3:
        raise TrialFileError(f"{trial.info.path}: trial metadata lacks the place geometry ('instance', 'coaster_size')")
    return mug, coaster


def _mug_solids(trial: TrialArrays, g: dict, color) -> tuple[Solids, Solids]:
    """The body and the handle of a mug of geometry ``g`` in its frame ``p_bottom``."""
    try:
        handle = handle_boxes(g)
        r, h = float(g["radius"]), float(g["height"])
    except (KeyError, TypeError, ValueError) as err:
        raise TrialFileError(f"{trial.info.path}: trial metadata lacks the mug geometry key {err}") from None
    return (Solids("cylinder", np.array([[r, h]]), se3.make_T(None, [0, 0, h / 2])[None], np.array([color])),
            Solids("box", np.array([s for s, _ in handle]), np.array([T for _, T in handle]), np.array([color] * len(handle))))


def _coaster(size, color) -> Solids:
    """A coaster of ``size`` in its frame ``p_target`` (the centre of its top face)."""
    size = np.array(size, dtype=float)
    return Solids("box", size[None], se3.make_T(None, [0, 0, -size[2] / 2])[None], np.array([color]))


def mug_poses(trial: TrialArrays) -> np.ndarray:
    """(N, 4, 4) the mug's true ``p_bottom`` in the world per tick."""
    p = np.column_stack([trial.truth_of(f"mug_{k}") for k in "xyz"])
    q = np.column_stack([trial.truth_of(f"mug_q{k}") for k in "xyzw"])
    return np.array([se3.T_from_pos_quat(pi, qi) for pi, qi in zip(p, q)])


@register_report_task("place")
class PlaceReport(ReportTask):
    scene_paths = (COASTER_PATH, MUG_BODY_PATH, MUG_HANDLE_PATH)
    series_paths = ("plots/bottom_height",)
    contact_title = "Contact and placing"

    def scene(self, trial: TrialArrays) -> dict[str, Solids]:
        """The coaster as built (the mug moves: ``scene_updates``); for an agent that fitted templates (pose_icp),
        its mug where the fit put it on the table and where the hand holds it as perceived, and its coaster
        where it was fitted."""
        _, coaster = _geometry(trial)
        solids = {COASTER_PATH: _coaster(coaster, COASTER_COLOR)}
        config = trial.info.trial.get("agent_config") or {}
        template, template_coaster = config.get("template_geometry"), config.get("template_coaster_size")
        fitted = fitted_frames(self.spec, trial.static_frames)
        if isinstance(template, dict) and isinstance(template_coaster, list) and len(template_coaster) == 3:
            for frame in [f for f in fitted if f.endswith("p_bottom_table_fitted")] + [HAND_BOTTOM_PATH]:
                solids[f"{frame}/template_body"], solids[f"{frame}/template_handle"] = _mug_solids(trial, template, TEMPLATE_COLOR)
            if TARGET_FITTED_PATH in fitted:
                solids[f"{TARGET_FITTED_PATH}/template"] = _coaster(template_coaster, TEMPLATE_COLOR)
        return solids

    def scene_updates(self, trial: TrialArrays, frames: np.ndarray):
        """The mug's solids at its true pose at every displayed tick (never static: static data would shadow
        these)."""
        poses = mug_poses(trial)
        mug = self.object_solids(trial)
        base = {MUG_BODY_PATH: mug["body"], MUG_HANDLE_PATH: mug["handle"]}
        for i in frames:
            yield i, {path: Solids(s.kind, s.sizes, poses[i] @ s.poses, s.colors) for path, s in base.items()}

    def object_solids(self, trial: TrialArrays) -> dict[str, Solids]:
        return dict(zip(("body", "handle"), _mug_solids(trial, _geometry(trial)[0], MUG_COLOR)))

    def series(self, trial: TrialArrays) -> dict[str, tuple[np.ndarray, list[str]]]:
        height = mug_poses(trial)[:, 2, 3] - trial.static("world", "p_target")[2, 3]
        return {"plots/bottom_height": (height[:, None], ["bottom above the coaster (m)"])}

    def summary_lines(self, trial: TrialArrays) -> list[str]:
        meta, outcome = trial.info.trial, trial.info.outcome or {}
        mug = meta.get("instance") or {}
        lines = [f"- mug: radius {1e3 * float(mug.get('radius', np.nan)):.0f} mm, height "
                 f"{1e3 * float(mug.get('height', np.nan)):.0f} mm, {meta.get('mug_start', 'standing')} on the table",
                 f"- detection error: mug {1e3 * float(meta.get('mug_detection_error_m', np.nan)):.1f} mm, "
                 f"coaster {1e3 * float(meta.get('target_detection_error_m', np.nan)):.1f} mm"]
        if outcome:
            lines.append(f"- outcome: {outcome.get('detail', '')}")
        return lines

    def failure_columns(self, fails: pd.DataFrame) -> dict[str, pd.Series]:
        start = fails["mug_start"] if "mug_start" in fails else pd.Series("standing", index=fails.index)
        return {"start": start.fillna("standing"), "mug height (mm)": (number(fails, "instance.height") * 1000.0).round(0),
                "bottom above the coaster at the end (mm)": (number(fails, f"outcome.{self.spec.progress}") * 1000.0).round(1)}
