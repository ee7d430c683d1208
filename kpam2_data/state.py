"""What an agent sees and what it outputs, in the nominal frame (paper Secs. III-B to III-D).

Observation: the oriented keypoints ``p_peg_end`` and ``p_hole_top`` and the virtual-sensor wrench at
``p_peg_end``: the contact wrench the environment applies to the peg, about p_peg_end, in nominal
axes ([fx, fy, fz, tx, ty, tz], N and N m; pressing the peg down on a surface gives fz > 0).
Action: the twist of ``p_peg_end`` ([vx, vy, vz, wx, wy, wz], m/s and rad/s, nominal axes).

``state_vector`` flattens an observation with a continuous rotation encoding (the first two columns
of each rotation matrix); ``STATE_NAMES`` names every entry. The same layout is recorded in
``/agent/state`` and exported for imitation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint

KEYPOINT_NAMES = ("p_peg_end", "p_hole_top")


def _keypoint_names(kp: str) -> list[str]:
    return [f"{kp}.{a}" for a in ("x", "y", "z")] + [f"{kp}.r{r}{c}" for c in (0, 1) for r in (0, 1, 2)]


POSE_NAMES = tuple(n for kp in KEYPOINT_NAMES for n in _keypoint_names(kp))
WRENCH_NAMES = tuple(f"wrench.{a}" for a in ("fx", "fy", "fz", "tx", "ty", "tz"))
STATE_NAMES = POSE_NAMES + WRENCH_NAMES
ACTION_NAMES = tuple(f"twist.{a}" for a in ("vx", "vy", "vz", "wx", "wy", "wz"))


@dataclass(frozen=True)
class KeypointObservation:
    t: float  # s since the closed-loop phase began
    p_peg_end: OrientedKeypoint
    p_hole_top: OrientedKeypoint
    wrench: np.ndarray  # (6,) virtual sensor at p_peg_end, nominal axes

    def pose_vector(self) -> np.ndarray:
        return np.concatenate([np.concatenate([kp.position, se3.rot_to_6d(kp.rotation)])
                               for kp in (self.p_peg_end, self.p_hole_top)])

    def state_vector(self) -> np.ndarray:
        return np.concatenate([self.pose_vector(), self.wrench])


@dataclass(frozen=True)
class AgentOutput:
    twist: np.ndarray  # (6,) of p_peg_end in nominal axes
    phase: str = ""
    done: bool = False  # the agent believes the task is finished (or gives up)
