"""What an agent sees and what it outputs, in the nominal frame (paper Secs. III-B to III-D).

Observation: the task's oriented keypoints (``kpam2_data.tasks``: for peg-hole ``p_peg_end`` and
``p_hole_top``) and the virtual-sensor wrench at the task's agent keypoint (``p_peg_end``): the contact
wrench the environment applies to the tool, about that keypoint, in nominal axes ([fx, fy, fz, tx, ty,
tz], N and N m; pressing the tool down on a surface gives fz > 0).
Action: the twist of the agent keypoint ([vx, vy, vz, wx, wy, wz], m/s and rad/s, nominal axes) and,
for tasks with wrench actions, the wrench the tool is to apply there ([fx, fy, fz, tx, ty, tz], the
force the environment feels, nominal axes).

``state_vector`` flattens an observation with a continuous rotation encoding (the first two columns
of each rotation matrix); ``pose_names`` names every entry, in the observation's keypoint order. The
same layout is recorded in ``/agent/state`` and exported for imitation. ``STATE_NAMES`` is peg-hole's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint

KEYPOINT_NAMES = ("p_peg_end", "p_hole_top")


def _keypoint_names(kp: str) -> list[str]:
    return [f"{kp}.{a}" for a in ("x", "y", "z")] + [f"{kp}.r{r}{c}" for c in (0, 1) for r in (0, 1, 2)]


def pose_names(keypoints) -> tuple[str, ...]:
    return tuple(n for kp in keypoints for n in _keypoint_names(kp))


POSE_NAMES = pose_names(KEYPOINT_NAMES)
WRENCH_NAMES = tuple(f"wrench.{a}" for a in ("fx", "fy", "fz", "tx", "ty", "tz"))
STATE_NAMES = POSE_NAMES + WRENCH_NAMES
ACTION_NAMES = tuple(f"twist.{a}" for a in ("vx", "vy", "vz", "wx", "wy", "wz"))
WRENCH_ACTION_NAMES = tuple(f"wrench_cmd.{a}" for a in ("fx", "fy", "fz", "tx", "ty", "tz"))


@dataclass(frozen=True)
class KeypointObservation:
    t: float  # s since the closed-loop phase began
    keypoints: dict[str, OrientedKeypoint]  # the task's keypoints, nominal frame, in its spec's order
    wrench: np.ndarray  # (6,) virtual sensor at the agent keypoint, nominal axes
    # (N, 3) points (m, nominal frame) of the depth camera's one capture: on the first observation only, for
    # agents that fit templates to it (``needs_cloud``; the 6-DoF-pose baseline). Not part of the state vector.
    cloud: np.ndarray | None = None

    def __getitem__(self, name: str) -> OrientedKeypoint:
        return self.keypoints[name]

    def pose_vector(self) -> np.ndarray:
        return np.concatenate([np.concatenate([kp.position, se3.rot_to_6d(kp.rotation)])
                               for kp in self.keypoints.values()])

    def state_vector(self) -> np.ndarray:
        return np.concatenate([self.pose_vector(), self.wrench])


@dataclass(frozen=True)
class AgentOutput:
    twist: np.ndarray  # (6,) of the agent keypoint in nominal axes
    phase: str = ""
    done: bool = False  # the agent believes the task is finished (or gives up)
    wrench: np.ndarray | None = None  # (6,) at the agent keypoint, nominal axes; wrench-action tasks only

    def action_vector(self) -> np.ndarray:
        return self.twist if self.wrench is None else np.concatenate([self.twist, self.wrench])


def observation_from_state(t: float, keypoints, values) -> KeypointObservation:
    """The observation a ``state_vector`` was made of (``keypoints``: their names, in order), rebuilt from a
    log: what an agent is given to label a recorded state again. Rotations come back through the 6D code."""
    values = np.asarray(values, dtype=float)
    kps = {}
    for i, name in enumerate(keypoints):
        row = values[9 * i:9 * i + 9]
        kps[name] = OrientedKeypoint(name, row[:3].copy(), se3.rot_from_6d(row[3:9]), "nominal")
    return KeypointObservation(float(t), kps, values[9 * len(kps):9 * len(kps) + 6].copy())
