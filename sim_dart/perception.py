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

    @property
    def effective_error(self) -> float:
        return self.two_step_error if self.two_step else self.error

    def as_metadata(self) -> dict:
        return {**asdict(self), "effective_error": self.effective_error}


def detect(true_kp: OrientedKeypoint, config: PerceptionConfig, rng: np.random.Generator) -> OrientedKeypoint:
    dp = se3.random_unit_vector(rng) * config.effective_error
    dR = se3.random_rotation_of_angle(rng, np.deg2rad(config.rotation_error_deg))
    return OrientedKeypoint(true_kp.name, true_kp.position + dp, dR @ true_kp.rotation, true_kp.frame)
