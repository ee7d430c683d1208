"""Force/torque at a keypoint (paper Sec. III-C).

``wrench_at_keypoint`` is the "virtual sensor": a wrist F/T reading moved to the oriented keypoint so
that it no longer depends on the grasp pose or on the object's unrelated geometry.
``estimate_wrench_from_joint_torques`` is eq. (1): the keypoint wrench that best explains the
external joint torques.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from kpam2_data import se3
from kpam2_data.small_linalg import solve


def wrench_at_keypoint(T_sensor_keypoint: np.ndarray, wrench_sensor: np.ndarray) -> np.ndarray:
    """Wrench measured at the sensor (expressed in the sensor frame, about its origin), as the same
    physical wrench about the keypoint origin, expressed in the keypoint frame."""
    return se3.transform_wrench(se3.T_inv(T_sensor_keypoint), wrench_sensor)


def estimate_wrench_from_joint_torques(J_keypoint: np.ndarray, tau_external: np.ndarray, damping: float = 1e-6) -> np.ndarray:
    """Eq. (1): argmin_f |J^T f - tau_external|^2 (gravity already removed from tau_external).

    ``J_keypoint`` maps joint velocity to the keypoint twist [v; w]. With tau_external = J^T F_contact
    (the arm's external torque reading), the result is the contact wrench the environment applies to
    the peg about the keypoint (same sign as the virtual sensor), in the frame of the Jacobian rows. A tiny
    damping keeps the solve defined near singular configurations.
    """
    J = np.asarray(J_keypoint, dtype=float)
    A = J @ J.T + _damping_eye(damping, J.shape[0])
    return solve(A, J @ np.asarray(tau_external, dtype=float))


@lru_cache(maxsize=8)
def _damping_eye(damping: float, n: int) -> np.ndarray:
    """damping * I (n x n), made once: eq. (1) is solved every agent tick."""
    A = damping * np.eye(n)
    A.flags.writeable = False
    return A


def estimate_wrenches_from_joint_torques(J_keypoint: np.ndarray, tau_external: np.ndarray,
                                         damping: float = 1e-6) -> np.ndarray:
    """``estimate_wrench_from_joint_torques`` of N ticks at once: Jacobians (N, 6, n), torques (N, n) -> (N, 6)."""
    J = np.asarray(J_keypoint, dtype=float)
    A = J @ np.transpose(J, (0, 2, 1)) + damping * np.eye(J.shape[1])
    return np.linalg.solve(A, np.einsum("nij,nj->ni", J, np.asarray(tau_external, dtype=float))[..., None])[..., 0]
