"""The nominal frame (paper Sec. III-D).

Agents see their inputs and produce their outputs in a nominal frame, aligned with the task's first
target keypoint as perceived at the start (``p_hole_top``), or, for a target that may be tilted
(``p_board_edge``), upright at it: its position and heading, z against gravity. Moving or rotating the
whole task on the table changes nothing the agent sees; the twist it outputs is mapped back to the
world before the joint-space controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint

NOMINAL_FRAME = "nominal"


@dataclass(frozen=True)
class NominalFrame:
    T_world_nominal: np.ndarray

    @classmethod
    def aligned_with(cls, keypoint: OrientedKeypoint) -> "NominalFrame":
        assert keypoint.frame == "world", "the nominal frame is defined from a keypoint in the world frame"
        return cls(keypoint.T.copy())

    @classmethod
    def upright_at(cls, keypoint: OrientedKeypoint) -> "NominalFrame":
        """At the keypoint, x along its x axis's heading in the world's x-y plane, z up (world z)."""
        assert keypoint.frame == "world", "the nominal frame is defined from a keypoint in the world frame"
        x = keypoint.rotation[:, 0]
        return cls(se3.make_T(se3.rot_z(float(np.arctan2(x[1], x[0]))), keypoint.position))

    @classmethod
    def for_task(cls, keypoint: OrientedKeypoint, kind: str) -> "NominalFrame":
        """``kind`` "target" (aligned with the keypoint) or "upright" (``kpam2_data.tasks.TaskSpec.nominal``)."""
        return cls.upright_at(keypoint) if kind == "upright" else cls.aligned_with(keypoint)

    @cached_property  # every observation maps through it: computed once (the frame is fixed)
    def T_nominal_world(self) -> np.ndarray:
        return se3.T_inv(self.T_world_nominal)

    def keypoint_to_nominal(self, kp: OrientedKeypoint) -> OrientedKeypoint:
        return kp.expressed_in(self.T_nominal_world, NOMINAL_FRAME)

    def keypoint_to_world(self, kp: OrientedKeypoint) -> OrientedKeypoint:
        return kp.expressed_in(self.T_world_nominal, "world")

    def vector6_to_nominal(self, v6_world: np.ndarray) -> np.ndarray:
        """A twist or wrench whose reference point is a keypoint (not the frame origin): only its
        expression frame changes, so this is a pure rotation."""
        return se3.rotate_6(self.T_nominal_world[:3, :3], v6_world)

    def vector6_to_world(self, v6_nominal: np.ndarray) -> np.ndarray:
        return se3.rotate_6(self.T_world_nominal[:3, :3], v6_nominal)
