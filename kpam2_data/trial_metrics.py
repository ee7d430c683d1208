"""The per-trial metrics of the report, from a trial's arrays (``kpam2_data.trial_arrays.TrialArrays``).

Two paths compute them with these same functions: the recorder, over the arrays it has recorded, writes
them into the outcome metadata (``kpam2.outcome`` key ``metrics``), so a report of fresh files decodes
no message; ``reports.metrics`` decodes older files and caches the result beside them. Generic metrics
(contact force and time, the agent's last phase) and the task's own, registered by task name
(insertion depth for peg-hole, the normal force while wiping). SI units.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from kpam2_data.registry import register
from kpam2_data.tasks import task_of

#: bump when the metrics change: every cache is recomputed and outcome metrics of another version are ignored.
METRICS_VERSION = 6
#: |force| of the keypoint wrench above which the tool is "in contact" (N). The tared virtual sensor
#: reads up to ~0.6 N in free motion (sensor noise and dynamics), contacts push 2-10 N.
CONTACT_FORCE_N = 1.0
#: points kept of a progress curve (for the report's plot without decoding again).
CURVE_POINTS = 200
#: height of the true peg tip above the true hole top (m) up to which a tick counts for the closest
#: approach to the hole axis: the tip at the fixture's surface or below it. Far above the fixture the
#: tip's distance to the axis says nothing about the search (it passes over the axis on the way down).
#: 3 mm: a peg tilted to search rests on the plate with its tip centre 1-3 mm up (radius x sin(tilt)).
SURFACE_BAND_M = 0.003
#: window of the moving mean whose least value says how far the normal force sagged while wiping (s):
#: long enough to ignore a single noisy tick, short enough to catch a lift of the felt.
FORCE_WINDOW_S = 0.05
#: |force| of the keypoint wrench (N) over which a tick counts as a press for the wrench's frame measures
#: (``wrench_frame_metrics``): well above the sensors' noise, so that a torque over a force is a lever arm.
PRESS_FORCE_N = 3.0
#: the closed loop's first ticks (s), before any contact (every task starts its tool above its target),
#: whose mean tares the raw wrist F/T and eq. (1)'s raw estimate as the runner's tare did the agents' sensor.
TARE_WINDOW_S = 0.2

_TASK_METRICS: dict[str, Callable] = {}


def register_task_metrics(task: str):
    def wrap(fn):
        register(_TASK_METRICS, task, fn, "metrics of task")
        return fn

    return wrap


def tick_period(t: np.ndarray) -> float:
    """The agent's tick (s): the median step of the clock (0 for a single tick)."""
    return float(np.median(np.diff(t))) if len(t) > 1 else 0.0


def thin(t: np.ndarray, values: np.ndarray, field: str, decimals: int) -> dict:
    """At most ``CURVE_POINTS`` evenly spaced samples of a series, as the metrics keep them."""
    step = max(1, int(np.ceil(len(values) / CURVE_POINTS)))
    return {"t": t[::step].round(4).tolist(), field: values[::step].round(decimals).tolist()}


def trial_metrics(arrays) -> dict:
    """The generic contact metrics of one trial merged with its task's own."""
    force = np.linalg.norm(arrays.wrench_keypoint[:, :3], axis=1)
    contact = force > CONTACT_FORCE_N
    in_contact = force[contact]
    generic = {
        "ticks": int(len(arrays.t)),
        "contact_threshold_n": CONTACT_FORCE_N,
        "peak_contact_force_n": float(in_contact.max()) if in_contact.size else None,
        "mean_contact_force_n": float(in_contact.mean()) if in_contact.size else None,
        "contact_time_s": float(contact.sum() * tick_period(arrays.t)),
        "first_contact_s": float(arrays.t[np.argmax(contact)]) if contact.any() else None,
        "last_phase": arrays.phases[-1][1] if arrays.phases else None,
    }
    task = task_of(arrays.info.trial)
    return generic | wrench_frame_metrics(arrays) | (_TASK_METRICS[task](arrays) if task in _TASK_METRICS else {})


def _lever(wrench: np.ndarray) -> float:
    """m: the median over ticks of |torque| / |force| (the force's moment arm about the wrench's point)."""
    return float(np.median(np.linalg.norm(wrench[:, 3:], axis=1) / np.linalg.norm(wrench[:, :3], axis=1)))


def wrench_frame_metrics(arrays) -> dict:
    """The paper's Fig. 6 over one trial's presses (ticks whose keypoint force is over ``PRESS_FORCE_N``): the
    moment arm of the contact force at the raw wrist F/T (tared over the first ``TARE_WINDOW_S``), which
    depends on the grasp and the tool's size, against the one at the agent keypoint (the virtual sensor), which
    a contact at the keypoint keeps near zero whatever the grasp; and how far eq. (1) on the external joint
    torques (tared alike, turned to the nominal axes) lies from the virtual sensor's force. Empty for a trial
    without the wrist's and eq. (1)'s topics (an import)."""
    kp, wrist, estimate = arrays.wrench_keypoint, arrays.wrench_wrist, arrays.wrench_estimate
    n_tare = int(np.searchsorted(arrays.t, TARE_WINDOW_S))
    if wrist.shape != kp.shape or estimate.shape != kp.shape or n_tare < 1 or ("world", "nominal") not in arrays.static_frames:
        return {}
    force = np.linalg.norm(kp[:, :3], axis=1)
    press = force > PRESS_FORCE_N
    press[:n_tare] = False
    if not press.any():
        return {"press_ticks": 0}
    wrist = wrist - wrist[:n_tare].mean(axis=0)
    R_nominal_world = arrays.static_frames[("world", "nominal")][:3, :3].T
    estimate = estimate - estimate[:n_tare].mean(axis=0)
    f_estimate = estimate[press, :3] @ R_nominal_world.T
    return {"press_ticks": int(press.sum()), "wrist_lever_m": _lever(wrist[press]), "keypoint_lever_m": _lever(kp[press]),
            "estimate_force_error_n": float(np.median(np.linalg.norm(f_estimate - kp[press, :3], axis=1))),
            "press_force_n": float(np.median(force[press]))}


def closest_axis_approach(tip_in_hole: np.ndarray) -> float | None:
    """Least lateral distance (m) of the tip from the hole axis, ``hypot(x, y)`` in ``p_hole_top``,
    over the ticks where the tip is at most ``SURFACE_BAND_M`` above the hole top; None if it never was."""
    low = tip_in_hole[:, 2] <= SURFACE_BAND_M
    if not low.any():
        return None
    return float(np.hypot(tip_in_hole[low, 0], tip_in_hole[low, 1]).min())


@register_task_metrics("peg_hole")
def peg_hole_metrics(arrays) -> dict:
    depth = arrays.insertion_depth()
    return {"max_insertion_depth_m": float(depth.max()), "final_insertion_depth_m": float(depth[-1]),
            "closest_axis_approach_m": closest_axis_approach(arrays.tip_in_hole()),
            "depth_curve": thin(arrays.t, depth, "depth_m", 6)}


def min_moving_mean(values: np.ndarray, mask: np.ndarray, n: int) -> float | None:
    """Least mean of ``n`` consecutive values that all lie in ``mask``; None if no such run exists."""
    if len(values) < n:
        return None
    sums = np.concatenate([[0.0], np.cumsum(np.where(mask, values, 0.0))])
    inside = np.concatenate([[0], np.cumsum(mask)])
    full = (inside[n:] - inside[:-n]) == n
    return float(((sums[n:] - sums[:-n])[full] / n).min()) if full.any() else None


@register_task_metrics("wiping")
def wiping_metrics(arrays) -> dict:
    force, offset, erased = (arrays.truth_of(n) for n in ("normal_force", "front_edge_offset", "erased_fraction"))
    on = arrays.truth_of("wiping") > 0.5
    dt = tick_period(arrays.t)
    window = max(1, int(round(FORCE_WINDOW_S / dt))) if dt > 0 else 1
    some = bool(on.any())
    return {"wiping_ticks": int(on.sum()), "wiping_time_s": float(on.sum() * dt),
            "wiping_force_mean_n": float(force[on].mean()) if some else None,
            "wiping_force_std_n": float(force[on].std()) if some else None,
            "wiping_force_min_mean_n": min_moving_mean(force, on, window),
            "max_front_edge_offset_m": float(np.abs(offset[on]).max()) if some else None,
            "final_erased_fraction": float(erased[-1]),
            "erased_curve": thin(arrays.t, erased, "erased", 4)}
