"""Wiping's report parts: the judge's ground truth (``/task/truth``) while wiping (normal force, the
front edge's offset from the board edge, the erased fraction), the whiteboard, the eraser and the ink
grid as the simulator built them (``kpam2_data.wiping``), the ink erased tick by tick, and its failure
columns."""

from __future__ import annotations

import numpy as np
import pandas as pd

from kpam2_data import se3
from kpam2_data.mcap_format import TrialFileError
from kpam2_data.trial_arrays import TrialArrays
from kpam2_data.trial_metrics import FORCE_WINDOW_S
from kpam2_data.wiping import board_box, eraser_boxes, erase, ink_cells
from reports.columns import GROUP, number, per_group, pose_columns, present, stat
from reports.rates import bin_labels, binned_rates
from reports.tasks import Curve, ReportTask, Solids, register_report_task

#: board tilt bins (deg) of the failure-by-tilt table: level-ish, moderate, steep within the 10-degree range.
TILT_BINS_DEG = (0.0, 3.0, 6.0, 10.0)
#: bins (mm) of the plan's vertical error: into the true board (-) or above it (+), a few millimetres apart.
GAP_BINS_MM = (-np.inf, -6.0, -3.0, 0.0, 3.0, 6.0, np.inf)
BOARD_COLOR = (240, 240, 235)
ERASER_COLOR = (60, 60, 70)
INK_COLOR = (30, 60, 200)
ERASED_COLOR = (215, 215, 210)
INK_FILL = 0.9  # an ink cell is drawn at this fraction of its size, so the grid shows
INK_THICKNESS = 0.0005  # m, drawn on top of the board's surface
BOARD_PATH = "world/p_board_edge/board"
INK_PATH = "world/p_board_edge/ink"
ERASER_PATH = "world/robot/panda_hand/p_center/eraser"


def pooled_mean_std(n: np.ndarray, mean: np.ndarray, std: np.ndarray) -> tuple[float, float] | None:
    """Mean and standard deviation of all samples together, from each part's count, mean and std."""
    keep = (n > 0) & np.isfinite(mean) & np.isfinite(std)
    if not keep.any():
        return None
    n, mean, std = n[keep], mean[keep], std[keep]
    total = n.sum()
    m = float((n * mean).sum() / total)
    return m, float(np.sqrt(max(0.0, (n * (std ** 2 + mean ** 2)).sum() / total - m * m)))


def _geometry(trial: TrialArrays) -> tuple[dict, dict]:
    meta = trial.info.trial
    eraser, board = meta.get("instance"), meta.get("board")
    if not isinstance(eraser, dict) or not isinstance(board, dict):
        raise TrialFileError(f"{trial.info.path}: trial metadata lacks the wiping geometry ('instance', 'board')")
    return eraser, board


def vertical_error_mm(done: pd.DataFrame) -> pd.Series | None:
    """Per trial (mm), how far above the true board (negative: into it) a plan that sets the perceived
    ``p_center`` on the perceived surface puts the true one: the perceived edge's height over the true
    board plane, plus the grasp's error along the felt's normal (trial metadata ``board_pose``,
    ``grasp_pose`` and their ``_perceived``). What an open-loop plan is left with; kpam2 presses it away."""
    poses = [pose_columns(done, k) for k in ("board_pose", "board_pose_perceived", "grasp_pose", "grasp_pose_perceived")]
    if any(p is None for p in poses):
        return None
    (p_edge, R_edge), (p_edge_seen, _), (p_grasp, _), (p_grasp_seen, R_grasp_seen) = poses
    board = np.einsum("ni,ni->n", R_edge[:, :, 2], p_edge_seen - p_edge)
    tool = np.einsum("ni,ni->n", R_grasp_seen[:, :, 2], p_grasp - p_grasp_seen)
    return pd.Series(1000.0 * (board + tool), index=done.index)


def _lacks(trial: TrialArrays, err: Exception) -> TrialFileError:
    return TrialFileError(f"{trial.info.path}: trial metadata lacks the wiping geometry key {err}")


def erase_ticks(trial: TrialArrays) -> np.ndarray:
    """(K,) the tick at which each ink cell (``ink_cells``) was erased, ``len(trial)`` where it never was:
    the erasing re-run tick by tick from the true ``p_center`` in the true ``p_board_edge`` and the true
    normal force, with the board's ``erase_force``."""
    eraser, board = _geometry(trial)
    try:
        cells, min_force = ink_cells(board), float(board["erase_force"])
        T_edge_center = se3.T_inv(trial.static("world", "p_board_edge")) @ trial.tool_in_world("p_center")
        force = trial.truth_of("normal_force")
        first = np.full(len(cells), len(trial))
        erased = np.zeros(len(cells), dtype=bool)
        for i in np.flatnonzero(force >= min_force):
            before = erased.copy()
            erase(erased, cells, T_edge_center[i], eraser, float(force[i]), min_force)
            first[erased & ~before] = i
    except (KeyError, TypeError) as err:
        raise _lacks(trial, err) from None
    return first


def _ink(cells: np.ndarray, erased: np.ndarray, cell: float) -> Solids:
    k = len(cells)
    centers = np.column_stack([cells, np.full(k, INK_THICKNESS / 2)])
    poses = np.repeat(np.eye(4)[None], k, axis=0)
    poses[:, :3, 3] = centers
    sizes = np.tile([cell * INK_FILL, cell * INK_FILL, INK_THICKNESS], (k, 1))
    return Solids("box", sizes, poses, np.where(erased[:, None], ERASED_COLOR, INK_COLOR))


def _boxes(boxes: list[tuple[np.ndarray, np.ndarray]], color) -> Solids:
    return Solids("box", np.array([size for size, _ in boxes]), np.array([T for _, T in boxes]),
                  np.array([color] * len(boxes)))


@register_report_task("wiping")
class WipingReport(ReportTask):
    scene_paths = (BOARD_PATH, INK_PATH, ERASER_PATH)
    series_paths = ("plots/normal_force", "plots/front_edge_offset", "plots/erased_fraction")
    contact_title = "Contact and wiping"
    boxplots = (("metrics.wiping_force_mean_n", "N", "Mean normal force while wiping", "wiping_normal_force"),
                ("metrics.wiping_force_min_mean_n", "N", f"Least {FORCE_WINDOW_S * 1000:g} ms mean normal force "
                 "while wiping", "wiping_min_normal_force"))
    curve = Curve("erased_curve", "erased", "erased ink (%)", 100.0, "Erased ink over time", "erased_fraction")

    def scene(self, trial: TrialArrays) -> dict[str, Solids]:
        eraser, board = _geometry(trial)
        try:
            return {BOARD_PATH: _boxes([board_box(board)], BOARD_COLOR),
                    ERASER_PATH: _boxes(eraser_boxes(eraser), ERASER_COLOR)}
        except (KeyError, TypeError) as err:
            raise _lacks(trial, err) from None

    def scene_updates(self, trial: TrialArrays, frames: np.ndarray):
        _, board = _geometry(trial)
        first, cells = erase_ticks(trial), ink_cells(board)
        shown = None
        for i in frames:
            erased = first <= i
            if shown is None or (erased != shown).any():
                shown = erased
                yield i, {INK_PATH: _ink(cells, erased, float(board["ink_cell"]))}

    def series(self, trial: TrialArrays) -> dict[str, tuple[np.ndarray, list[str]]]:
        force = trial.truth_of("normal_force")[:, None]
        if trial.wrench_cmd is not None:  # the commanded force along the nominal z (the board normal, untilted)
            force = np.column_stack([force, trial.wrench_cmd[:, 2]])
        return {"plots/normal_force": (force, ["normal force (N)", "commanded fz (N)"][:force.shape[1]]),
                "plots/front_edge_offset": (trial.truth_of("front_edge_offset")[:, None], ["front edge offset (m)"]),
                "plots/erased_fraction": (trial.truth_of("erased_fraction")[:, None], ["erased fraction"])}

    def summary_lines(self, trial: TrialArrays) -> list[str]:
        meta, outcome = trial.info.trial, trial.info.outcome or {}
        eraser, board = meta.get("instance") or {}, meta.get("board") or {}
        lines = [f"- eraser: {eraser.get('kind')}, felt {1e3 * float(eraser.get('felt_x', np.nan)):.0f} x "
                 f"{1e3 * float(eraser.get('felt_y', np.nan)):.0f} mm, friction {eraser.get('friction')}",
                 f"- board: tilt {float(meta.get('board_tilt_deg', np.nan)):.1f} deg, ink erased at "
                 f"{board.get('erase_force')} N and more",
                 f"- detection error: board {1e3 * float(meta.get('board_detection_error_m', np.nan)):.1f} mm, "
                 f"eraser {1e3 * float(meta.get('eraser_detection_error_m', np.nan)):.1f} mm"]
        if outcome:
            lines.append(f"- outcome: {outcome.get('detail', '')}, erased "
                         f"{100 * float(outcome.get('erased_fraction', np.nan)):.1f}% of the ink")
        return lines

    def contact_text(self) -> str:
        return (f"{super().contact_text()} Normal force: the felt's true contact force along the true board normal "
                "(/task/truth normal_force), mean and standard deviation over every tick of every trial while wiping "
                f"(truth 'wiping' = 1); least {FORCE_WINDOW_S * 1000:g} ms mean: the lowest moving mean of it over "
                "the group's trials. Edge offset: the true p_front's distance from the true board edge while wiping. "
                "Erased: the outcome's erased fraction of the ink.")

    def contact_table(self, done: pd.DataFrame) -> pd.DataFrame:
        return per_group(done, self._contact_row)

    def _contact_row(self, group: pd.DataFrame) -> dict:
        ticks = number(group, "metrics.wiping_ticks").fillna(0).to_numpy()
        pooled = pooled_mean_std(ticks, number(group, "metrics.wiping_force_mean_n").to_numpy(),
                                 number(group, "metrics.wiping_force_std_n").to_numpy())
        done = present(group, "time_to_insert_s")
        return {"trials": len(group), "wiping": int((ticks > 0).sum()),
                "normal force N (mean)": f"{pooled[0]:.2f}" if pooled else "-",
                "normal force N (std)": f"{pooled[1]:.2f}" if pooled else "-",
                f"least {FORCE_WINDOW_S * 1000:g} ms mean force N":
                    stat(present(group, "metrics.wiping_force_min_mean_n"), np.min),
                "max edge offset mm": stat(present(group, "metrics.max_front_edge_offset_m") * 1000.0, np.max),
                "erased % (mean)": stat(present(group, f"outcome.{self.spec.progress}") * 100.0, np.mean),
                "peak force N (max)": stat(present(group, "metrics.peak_contact_force_n"), np.max),
                "successes": len(done), "duration s (median)": stat(done, np.median)}

    def extra_tables(self, done: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
        """Failure rate by the board's true tilt and by the plan's vertical error: where a plan without force
        feedback is expected to fail (the paper: above the board it never touches, below it pushes in)."""
        tables = []
        if "board_tilt_deg" in done and not done["board_tilt_deg"].isna().all():
            tables.append(("Failure rate by board tilt",
                           binned_rates(done, number(done, "board_tilt_deg"), TILT_BINS_DEG, bin_labels(TILT_BINS_DEG),
                                        "board tilt (deg)", GROUP)))
        gap = vertical_error_mm(done)
        if gap is not None and gap.notna().any():
            labels = bin_labels(GAP_BINS_MM, " to ")
            tables.append(("Failure rate by the vertical detection error (board height and grasp, mm above the "
                           "true board where a plan on the perceived surface puts the felt)",
                           binned_rates(done, gap, GAP_BINS_MM, labels, "vertical error (mm)", GROUP)))
        return tables

    def failure_text(self) -> str:
        return (f"Least normal force: the lowest {FORCE_WINDOW_S * 1000:g} ms moving mean of the felt's true normal "
                "force while wiping ('-': it never wiped that long). Max edge offset: the greatest distance of the "
                "true p_front from the true board edge while wiping. Erased: the outcome's erased fraction of the ink.")

    def failure_columns(self, fails: pd.DataFrame) -> dict[str, pd.Series]:
        return {f"least normal force, {FORCE_WINDOW_S * 1000:g} ms mean (N)":
                number(fails, "metrics.wiping_force_min_mean_n").round(1),
                "max edge offset (mm)": (number(fails, "metrics.max_front_edge_offset_m") * 1000.0).round(1),
                "erased (%)": (number(fails, f"outcome.{self.spec.progress}") * 100.0).round(1)}
