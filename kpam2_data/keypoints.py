"""Oriented keypoints: a named point with a local frame (paper Sec. III-A).

For peg-hole insertion ``p_peg_end`` sits at the peg tip and ``p_hole_top`` at the centre of the hole
opening. Both z axes point up along the peg / hole axis (out of the hole), so the peg is aligned for
insertion when the two frames have the same rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3


@dataclass(frozen=True)
class OrientedKeypoint:
    name: str
    position: np.ndarray  # (3,) metres, in `frame`
    rotation: np.ndarray  # (3, 3) columns are the keypoint's x, y, z axes, in `frame`
    frame: str = "world"

    @classmethod
    def from_T(cls, name: str, T: np.ndarray, frame: str = "world") -> "OrientedKeypoint":
        return cls(name, T[:3, 3].copy(), T[:3, :3].copy(), frame)

    @property
    def T(self) -> np.ndarray:
        return se3.make_T(self.rotation, self.position)

    @property
    def quaternion(self) -> np.ndarray:
        return se3.rot_to_quat(self.rotation)

    def expressed_in(self, T_new_frame: np.ndarray, new_frame: str) -> "OrientedKeypoint":
        """The same keypoint expressed in another frame; ``T_new_frame`` is T_new_old."""
        return OrientedKeypoint.from_T(self.name, T_new_frame @ self.T, new_frame)
