"""Simulated keypoint perception, the paper's way (Sec. V-B).

Before the trial a camera detects the oriented keypoints once. A detection is the true keypoint moved by
exactly ``error`` metres in a uniformly random direction and rotated by ``rotation_error_deg`` about a
random axis; ``two_step`` (a second, closer look) uses ``two_step_error`` instead. After the grasp the
peg keypoint is tracked through the robot's kinematics (``policies.tracking``), so this one detection
error stays with it for the whole trial, as on the robot.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint


@dataclass(frozen=True)
class PerceptionConfig:
    error: float = 0.005  # m
    two_step: bool = False
    two_step_error: float = 0.002  # m
    rotation_error_deg: float = 0.3
    # After a pick: the fingers close symmetrically and centre what they hold (as the hand's rack does), so the
    # perceived object axis is moved across, along the closing direction, onto the fingers' midpoint.
    centre_in_fingers: bool = True

    @property
    def effective_error(self) -> float:
        return self.two_step_error if self.two_step else self.error

    def as_metadata(self) -> dict:
        return {**asdict(self), "effective_error": self.effective_error}


def detect(true_kp: OrientedKeypoint, config: PerceptionConfig, rng: np.random.Generator) -> OrientedKeypoint:
    dp = se3.random_unit_vector(rng) * config.effective_error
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
