"""The one place for SE(3) math in kpam2.

Conventions used everywhere in the project:
- Quaternions are ``[x, y, z, w]`` (the ROS / geometry_msgs order), unit norm.
- A pose ``T_a_b`` is a 4x4 homogeneous matrix: the pose of frame ``b`` expressed in frame ``a``,
  so ``p_a = T_a_b @ p_b``. ``T_a_c = T_a_b @ T_b_c``.
- Twists and wrenches are 6-vectors ``[linear; angular]``: ``[vx, vy, vz, wx, wy, wz]`` and
  ``[fx, fy, fz, tx, ty, tz]`` (the Pinocchio and ROS order; DART's own is the reverse).
- Units: metres, radians, seconds, newtons, newton-metres.
"""

from __future__ import annotations

import math

import numpy as np

from kpam2_data.small_linalg import norm

_EPS = 1e-12
_I3, _I4 = np.eye(3), np.eye(4)  # copied, not rebuilt: np.eye costs more than the rest of a small transform


def cross(a, b) -> np.ndarray:
    """a x b for 3-vectors (np.cross costs ~20 us a call on small arrays; this is the hot path)."""
    a0, a1, a2 = a[0], a[1], a[2]
    b0, b1, b2 = b[0], b[1], b[2]
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def so3_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis * angle)."""
    rotvec = np.asarray(rotvec, dtype=float)
    theta = float(norm(rotvec))
    K = skew(rotvec)
    if theta < 1e-8:
        return _I3 + K + 0.5 * K @ K
    return _I3 + np.sin(theta) / theta * K + (1.0 - np.cos(theta)) / theta**2 * K @ K


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix, angle in [0, pi]."""
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    # atan2 keeps full precision near 0 and pi, where arccos of the trace does not.
    theta = float(np.arctan2(0.5 * norm(w), (np.trace(R) - 1.0) / 2.0))
    if theta < 1e-6:
        return 0.5 * w
    if np.pi - theta < 1e-4:
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        B = ((R + R.T) / 2.0 + np.eye(3)) / 2.0  # symmetric part only: sin(theta) [axis]x is not an axis
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        i = int(np.argmax(axis))
        axis = B[:, i] / max(np.sqrt(B[i, i]), _EPS)
        if np.dot(axis, w) < 0:
            axis = -axis
        return theta * axis / np.linalg.norm(axis)
    return theta / (2.0 * np.sin(theta)) * w


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    x, y, z, w = (q / norm(q)).tolist()  # Python floats: the same arithmetic, without numpy's per-scalar cost
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat_tuple(m) -> tuple[float, float, float, float]:
    """Unit quaternion [x, y, z, w], w >= 0, of the rotation block of a 3x3 or 4x4 (array or nested
    lists), in plain Python floats: about 10x faster than numpy for one matrix (the recorder's hot path)."""
    m00, m01, m02 = m[0][0], m[0][1], m[0][2]
    m10, m11, m12 = m[1][0], m[1][1], m[1][2]
    m20, m21, m22 = m[2][0], m[2][1], m[2][2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        x, y, z, w = (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 1e-12))
        x, y, z, w = 0.25 * s, (m10 + m01) / s, (m20 + m02) / s, (m21 - m12) / s
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m22 - m00, 1e-12))
        x, y, z, w = (m01 + m10) / s, 0.25 * s, (m21 + m12) / s, (m02 - m20) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 1e-12))
        x, y, z, w = (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        n = -n
    return x / n, y / n, z / n, w / n


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion [x, y, z, w] with w >= 0."""
    return np.array(rot_to_quat_tuple(np.asarray(R, dtype=float).tolist()))


def rot_to_6d(R: np.ndarray) -> np.ndarray:
    """Continuous rotation encoding: the first two columns of R (Zhou et al. 2019)."""
    return np.concatenate([R[:, 0], R[:, 1]])


def rot_from_6d(d6: np.ndarray) -> np.ndarray:
    a, b = np.asarray(d6[:3], dtype=float), np.asarray(d6[3:6], dtype=float)
    x = a / np.linalg.norm(a)
    b = b - np.dot(x, b) * x
    y = b / np.linalg.norm(b)
    return np.stack([x, y, cross(x, y)], axis=1)


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_T(R: np.ndarray | None = None, p: np.ndarray | None = None) -> np.ndarray:
    T = _I4.copy()
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def T_from_pos_quat(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return make_T(quat_to_rot(q), p)


def T_to_pos_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return T[:3, 3].copy(), rot_to_quat(T[:3, :3])


def pose_to_dict(T: np.ndarray) -> dict:
    """A pose as the trial metadata writes it: ``{"position": [x, y, z] (m), "quaternion_xyzw": [x, y, z, w]}``."""
    p, q = T_to_pos_quat(T)
    return {"position": p.tolist(), "quaternion_xyzw": q.tolist()}


def pose_from_dict(pose: dict) -> np.ndarray:
    """The inverse of ``pose_to_dict``."""
    return T_from_pos_quat(np.asarray(pose["position"], dtype=float), np.asarray(pose["quaternion_xyzw"], dtype=float))


def T_inv(T: np.ndarray) -> np.ndarray:
    R, p = T[:3, :3], T[:3, 3]
    Ti = _I4.copy()
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ p
    return Ti


def transform_point(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return T[:3, :3] @ p + T[:3, 3]


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points, each mapped by ``T``."""
    return np.asarray(points) @ T[:3, :3].T + T[:3, 3]


def se3_log(T: np.ndarray) -> np.ndarray:
    """Pose error as [translation; rotation vector] (not the screw log: the two parts are decoupled)."""
    return np.concatenate([T[:3, 3], so3_log(T[:3, :3])])


def twist_adjoint(T_a_b: np.ndarray) -> np.ndarray:
    """6x6 map of a twist [v; w] of frame b, expressed in b, to the same rigid motion expressed in a
    with reference point at a's origin."""
    R, p = T_a_b[:3, :3], T_a_b[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[:3, 3:] = skew(p) @ R
    Ad[3:, 3:] = R
    return Ad


def transform_twist(T_a_b: np.ndarray, twist_b: np.ndarray) -> np.ndarray:
    return twist_adjoint(T_a_b) @ twist_b


def transform_wrench(T_a_b: np.ndarray, wrench_b: np.ndarray) -> np.ndarray:
    """A wrench [f; tau] acting at b's origin, expressed in b, re-expressed in a about a's origin."""
    R, p = T_a_b[:3, :3], T_a_b[:3, 3]
    f = R @ wrench_b[:3]
    tau = R @ wrench_b[3:] + cross(p, f)
    return np.concatenate([f, tau])


def transform_wrenches(T_a_b: np.ndarray, wrenches_b: np.ndarray) -> np.ndarray:
    """``transform_wrench`` of N wrenches (N, 6) through N transforms (N, 4, 4), in one go."""
    R, p = T_a_b[:, :3, :3], T_a_b[:, :3, 3]
    f = np.einsum("nij,nj->ni", R, wrenches_b[:, :3])
    tau = np.einsum("nij,nj->ni", R, wrenches_b[:, 3:]) + np.cross(p, f)
    return np.concatenate([f, tau], axis=1)


def rotate_6s(R: np.ndarray, v6: np.ndarray) -> np.ndarray:
    """``rotate_6`` of N twists or wrenches (N, 6) by one rotation (3, 3) or N of them (N, 3, 3)."""
    if R.ndim == 2:
        return np.concatenate([v6[:, :3] @ R.T, v6[:, 3:] @ R.T], axis=1)
    return np.concatenate([np.einsum("nij,nj->ni", R, v6[:, :3]), np.einsum("nij,nj->ni", R, v6[:, 3:])], axis=1)


def T_invs(T: np.ndarray) -> np.ndarray:
    """``T_inv`` of N transforms (N, 4, 4)."""
    out = np.zeros_like(T)
    Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def rotate_6(R: np.ndarray, v6: np.ndarray) -> np.ndarray:
    """Re-express a twist or wrench in a rotated frame without moving its reference point."""
    return np.concatenate([R @ v6[:3], R @ v6[3:]])


def random_unit_vector(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def random_rotation_of_angle(rng: np.random.Generator, angle: float) -> np.ndarray:
    """A rotation by exactly ``angle`` radians about a uniformly random axis."""
    return so3_exp(random_unit_vector(rng) * angle)
