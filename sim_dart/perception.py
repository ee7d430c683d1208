"""Simulated keypoint perception, the paper's way (Sec. V-B).

Before the trial the camera detects the oriented keypoints from the start view. A detection is the true
keypoint moved by exactly ``error_at(distance)`` metres in a uniformly random direction and rotated by
``rotation_error_deg`` about a random axis. The error is one function of the camera's distance to what it
sees, for every detection: proportional to it (a fixed angular error), ``error`` at ``view_distance``, the
start view's (the paper: about 5 mm at 80 cm). With ``two_step`` the task's target is seen a second time
(the paper's "second, more accurate perception"): the arm moves the wrist camera to ``look_distance`` above
the first detection (``recorders.look``) and the error follows from where the camera really is (about 2 mm
at 32 cm). After the grasp the tool keypoint is tracked through the robot's kinematics, so its detection
error stays with it for the whole trial, as on the robot.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint


@dataclass(frozen=True)
class PerceptionConfig:
    error: float = 0.005  # m, at view_distance
    two_step: bool = False
    view_distance: float = 0.8  # m: the start view's, from which every keypoint is first detected
    look_distance: float = 0.32  # m: the wrist camera above the first detection, at the second look
    rotation_error_deg: float = 0.3
    # After a pick: the fingers close symmetrically and centre what they hold (as the hand's rack does), so the
    # perceived object axis is moved across, along the closing direction, onto the fingers' midpoint.
    centre_in_fingers: bool = True

    def __post_init__(self):
        for name in ("view_distance", "look_distance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"perception {name} must be positive, got {getattr(self, name)!r}")

    def error_at(self, distance: float) -> float:
        """m: a detection's error from ``distance`` (m) away; ``error`` at ``view_distance``."""
        return self.error * (distance / self.view_distance)

    @property
    def effective_error(self) -> float:
        """The target's error as planned: the second look's from ``look_distance`` where two-step is on."""
        return self.error_at(self.look_distance) if self.two_step else self.error

    def as_metadata(self) -> dict:
        return {**asdict(self), "effective_error": self.effective_error}


def detect(true_kp: OrientedKeypoint, config: PerceptionConfig, rng: np.random.Generator,
           distance: float | None = None) -> OrientedKeypoint:
    """One detection of ``true_kp`` from ``distance`` (m; None: from the start view, ``view_distance``)."""
    dp = se3.random_unit_vector(rng) * config.error_at(config.view_distance if distance is None else distance)
    dR = se3.random_rotation_of_angle(rng, np.deg2rad(config.rotation_error_deg))
    return OrientedKeypoint(true_kp.name, true_kp.position + dp, dR @ true_kp.rotation, true_kp.frame)


def centred_in_fingers(T_hand_keypoints: dict[str, np.ndarray], T_hand_axis: np.ndarray, finger_positions,
                       height: float) -> dict[str, np.ndarray]:
    """The perceived keypoints of a grasped object (hand frame) moved along the fingers' closing axis (the
    hand's y) so that the perceived object axis (z of ``T_hand_axis``, through its origin) passes through the
    fingers' midpoint at ``height`` (hand z, where the pads hold it). Finger positions in FINGER_JOINTS
    order: the left finger is at +q1 on the hand's y, the right one at -q2."""
    mid = (float(finger_positions[0]) - float(finger_positions[1])) / 2.0
    o, a = T_hand_axis[:3, 3], T_hand_axis[:3, 2]
    y_axis = o[1] + (height - o[2]) / a[2] * a[1]
    shift = se3.make_T(None, [0.0, mid - y_axis, 0.0])
    return {name: shift @ T for name, T in T_hand_keypoints.items()}
