"""kpam2_data.se3 and kpam2_data.wrench: property tests (hypothesis) of the project's one SE(3) module.

Conventions under test: quaternions [x, y, z, w]; T_a_b 4x4 with p_a = T_a_b p_b; twists and wrenches
[linear; angular].
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from kpam2_data import se3
from kpam2_data.wrench import estimate_wrench_from_joint_torques, wrench_at_keypoint

settings.register_profile("kpam2_se3", max_examples=150, deadline=None)
settings.load_profile("kpam2_se3")

finite = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
vec6 = st.tuples(*(st.floats(-10.0, 10.0, allow_nan=False) for _ in range(6))).map(np.array)


@st.composite
def unit_quaternions(draw):
    q = np.array(draw(st.tuples(finite, finite, finite, finite)), dtype=float)
    assume(np.linalg.norm(q) > 0.1)
    return q / np.linalg.norm(q)


@st.composite
def unit_axes(draw):
    a = draw(vec3)
    assume(np.linalg.norm(a) > 0.1)
    return a / np.linalg.norm(a)


rotations = unit_quaternions().map(se3.quat_to_rot)


@st.composite
def poses(draw, scale: float = 1.0):
    return se3.make_T(draw(rotations), draw(vec3) * scale)


def assert_rotation(R, tol=1e-12):
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=tol)
    assert abs(np.linalg.det(R) - 1.0) < tol


# --- quaternions ----------------------------------------------------------------------------------

@given(unit_quaternions())
def test_quaternion_rotation_round_trip(q):
    R = se3.quat_to_rot(q)
    assert_rotation(R)
    np.testing.assert_allclose(se3.quat_to_rot(-q), R, atol=1e-14)  # q and -q: the same rotation
    q2 = se3.rot_to_quat(R)
    assert q2[3] >= 0.0
    assert abs(np.linalg.norm(q2) - 1.0) < 1e-12
    # Same rotation, so q2 = +-q; with w >= 0 the sign is fixed unless w == 0.
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9
    if abs(q[3]) > 1e-6:
        np.testing.assert_allclose(q2, q * np.sign(q[3]), atol=1e-9)
    np.testing.assert_allclose(se3.quat_to_rot(q2), R, atol=1e-12)


@given(unit_axes(), st.floats(0.0, np.pi))
def test_quaternion_is_xyzw_axis_angle(axis, angle):
    """[x, y, z, w] = [sin(a/2) axis, cos(a/2)] is the rotation by a about axis (so3_exp)."""
    q = np.concatenate([np.sin(angle / 2) * axis, [np.cos(angle / 2)]])
    np.testing.assert_allclose(se3.quat_to_rot(q), se3.so3_exp(axis * angle), atol=1e-12)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 1], [0.3, -0.2, 0.9]])
def test_rot_to_quat_half_turns(axis):
    """trace(R) = -1: the branch that does not divide by w."""
    axis = np.array(axis, dtype=float) / np.linalg.norm(axis)
    R = se3.so3_exp(np.pi * axis)
    q = se3.rot_to_quat(R)
    assert abs(q[3]) < 1e-12 and q[3] >= 0.0
    np.testing.assert_allclose(se3.quat_to_rot(q), R, atol=1e-12)
    assert abs(abs(q[:3] @ axis) - 1.0) < 1e-12


def test_rot_z_quaternion():
    a = 0.7
    np.testing.assert_allclose(se3.rot_to_quat(se3.rot_z(a)), [0, 0, np.sin(a / 2), np.cos(a / 2)], atol=1e-15)
    p, q = se3.T_to_pos_quat(se3.T_from_pos_quat(np.array([1.0, 2.0, 3.0]), np.array([0, 0, np.sin(a / 2), np.cos(a / 2)])))
    np.testing.assert_allclose(p, [1, 2, 3])
    np.testing.assert_allclose(q, [0, 0, np.sin(a / 2), np.cos(a / 2)], atol=1e-15)


# --- so3_exp / so3_log ----------------------------------------------------------------------------

angles = st.one_of(
    st.floats(0.0, np.pi - 1e-3),
    st.floats(-12.0, -2.0).map(lambda e: 10.0**e),  # near 0 (both branches of exp and log)
    st.just(0.0),
)


@given(unit_axes(), angles)
def test_so3_exp_log_round_trip(axis, angle):
    rotvec = axis * angle
    R = se3.so3_exp(rotvec)
    assert_rotation(R)
    r = se3.so3_log(R)
    np.testing.assert_allclose(r, rotvec, atol=1e-9)
    np.testing.assert_allclose(se3.so3_exp(r), R, atol=1e-12)


@given(rotations)
def test_so3_log_exp_round_trip(R):
    r = se3.so3_log(R)
    assert np.linalg.norm(r) <= np.pi + 1e-12
    np.testing.assert_allclose(se3.so3_exp(r), R, atol=2e-8)


@given(unit_axes(), st.floats(1.01e-4, 1e-3))
def test_so3_exp_log_near_pi_general_branch(axis, gap):
    """pi - 1e-3 .. pi - 1e-4 (just outside the special branch)."""
    R = se3.so3_exp(axis * (np.pi - gap))
    np.testing.assert_allclose(se3.so3_exp(se3.so3_log(R)), R, atol=1e-10)


@pytest.mark.parametrize("gap", [
    0.0, 1e-12, 1e-9, 1e-7, 2e-6, 1e-5, 5e-5, 9.9e-5, 1.01e-4, 1e-3,
])
def test_so3_log_near_pi(gap):
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(50):
        axis = se3.random_unit_vector(rng)
        R = se3.so3_exp(axis * (np.pi - gap))
        r = se3.so3_log(R)
        worst = max(worst, np.abs(se3.so3_exp(r) - R).max())
        assert abs(np.linalg.norm(r) - (np.pi - gap)) < 1e-10
    assert worst < 2e-8, worst  # the symmetric-part axis is exact to O((pi - theta)^2)


def test_so3_log_small_angle_accuracy():
    axis = np.array([0.6, 0.0, 0.8])
    for angle in (1e-9, 1e-7, 0.99e-6, 1.01e-6, 1e-4):
        np.testing.assert_allclose(se3.so3_log(se3.so3_exp(axis * angle)), axis * angle, rtol=1e-8, atol=1e-20)


# --- 6d encoding, inverse -------------------------------------------------------------------------

@given(rotations)
def test_rot_6d_round_trip(R):
    d6 = se3.rot_to_6d(R)
    assert d6.shape == (6,)
    np.testing.assert_allclose(se3.rot_from_6d(d6), R, atol=1e-12)


@given(rotations, vec6, st.floats(0.2, 5.0), st.floats(0.2, 5.0))
def test_rot_from_6d_projects_to_a_rotation(R, noise, s1, s2):
    d6 = np.concatenate([s1 * R[:, 0], s2 * R[:, 1]]) + 0.001 * noise
    R2 = se3.rot_from_6d(d6)
    assert_rotation(R2)
    np.testing.assert_allclose(R2[:, 0], d6[:3] / np.linalg.norm(d6[:3]), atol=1e-12)  # Gram-Schmidt keeps a
    assert np.linalg.norm(se3.so3_log(R2 @ R.T)) < 0.1


@given(poses(scale=2.0))
def test_pose_dict_round_trip_through_json(T):
    """The trial metadata's pose form: plain lists that survive JSON, quaternion [x, y, z, w]."""
    import json
    d = json.loads(json.dumps(se3.pose_to_dict(T)))
    assert set(d) == {"position", "quaternion_xyzw"} and len(d["position"]) == 3 and len(d["quaternion_xyzw"]) == 4
    np.testing.assert_allclose(d["quaternion_xyzw"], se3.rot_to_quat(T[:3, :3]), atol=0)
    np.testing.assert_allclose(se3.pose_from_dict(d), T, atol=1e-12)


@given(poses(scale=2.0))
def test_T_inv(T):
    Ti = se3.T_inv(T)
    np.testing.assert_allclose(Ti @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(T @ Ti, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(Ti, np.linalg.inv(T), atol=1e-12)
    p = np.array([0.3, -0.1, 0.7])
    np.testing.assert_allclose(se3.transform_point(Ti, se3.transform_point(T, p)), p, atol=1e-12)


# --- twists ---------------------------------------------------------------------------------------

@given(poses(), vec6, vec3)
def test_transform_twist_matches_finite_differences(T0, twist_b, p_body):
    """Frame b moves as T_a_b(t) = T0 (R(t w), t v): body twist [v; w] at t = 0. Every rigid point of it
    moves with v_a + w_a x p_a, where [v_a; w_a] = transform_twist(T0, [v; w])."""
    v, w = twist_b[:3] * 0.1, twist_b[3:] * 0.1

    def T(t):
        return T0 @ se3.make_T(se3.so3_exp(t * w), t * v)

    h = 1e-5
    Tp, Tm = T(h), T(-h)
    twist_a = se3.transform_twist(T0, np.concatenate([v, w]))
    # The velocity of the point fixed on the body at p_body.
    p_dot_fd = (se3.transform_point(Tp, p_body) - se3.transform_point(Tm, p_body)) / (2 * h)
    p_a = se3.transform_point(T0, p_body)
    np.testing.assert_allclose(twist_a[:3] + np.cross(twist_a[3:], p_a), p_dot_fd, atol=1e-8)
    # The point of the body that coincides with a's origin moves with v_a.
    p_origin_body = se3.transform_point(se3.T_inv(T0), np.zeros(3))
    v_origin_fd = (se3.transform_point(Tp, p_origin_body) - se3.transform_point(Tm, p_origin_body)) / (2 * h)
    np.testing.assert_allclose(twist_a[:3], v_origin_fd, atol=1e-8)
    # Angular velocity: dR/dt R^T = [w_a]x.
    w_fd = se3.so3_log(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
    np.testing.assert_allclose(twist_a[3:], w_fd, atol=1e-8)


@given(poses(), poses(), vec6)
def test_twist_adjoint_composes(T_ab, T_bc, twist_c):
    np.testing.assert_allclose(se3.twist_adjoint(T_ab @ T_bc), se3.twist_adjoint(T_ab) @ se3.twist_adjoint(T_bc), atol=1e-12)
    np.testing.assert_allclose(se3.transform_twist(se3.T_inv(T_ab), se3.transform_twist(T_ab, twist_c)), twist_c, atol=1e-10)


# --- wrenches -------------------------------------------------------------------------------------

@given(poses(scale=2.0), vec6, vec6)
def test_transform_wrench_preserves_power(T, twist_b, wrench_b):
    p_b = wrench_b @ twist_b
    p_a = se3.transform_wrench(T, wrench_b) @ se3.transform_twist(T, twist_b)
    assert abs(p_a - p_b) < 1e-9 * (1.0 + abs(p_b) + np.linalg.norm(wrench_b) * np.linalg.norm(twist_b))


@given(poses(), vec3, vec3)
def test_transform_wrench_of_a_point_force(T_ab, force_b, point_b):
    """A force f applied at x (both in b): [f; x x f] about b; about a it is [R f; (T x) x (R f)]."""
    w_b = np.concatenate([force_b, np.cross(point_b, force_b)])
    w_a = se3.transform_wrench(T_ab, w_b)
    f_a = T_ab[:3, :3] @ force_b
    np.testing.assert_allclose(w_a, np.concatenate([f_a, np.cross(se3.transform_point(T_ab, point_b), f_a)]), atol=1e-12)


@given(poses(scale=0.3), poses(scale=0.3), vec3, vec3)
def test_wrench_at_keypoint_is_one_physical_wrench(T_s_k1, T_k1_k2, force_s, point_s):
    """A force applied at a point, read at the sensor, moved to a keypoint: the same physical force at
    the same point, whichever keypoint; two moves compose into one."""
    w_s = np.concatenate([force_s, np.cross(point_s, force_s)])
    for T_s_k in (T_s_k1, T_s_k1 @ T_k1_k2):
        w_k = wrench_at_keypoint(T_s_k, w_s)
        R, p = T_s_k[:3, :3], T_s_k[:3, 3]
        f_k = R.T @ force_s
        x_k = R.T @ (point_s - p)  # the point of application in the keypoint frame
        np.testing.assert_allclose(w_k, np.concatenate([f_k, np.cross(x_k, f_k)]), atol=1e-12)
    two_moves = wrench_at_keypoint(T_k1_k2, wrench_at_keypoint(T_s_k1, w_s))
    np.testing.assert_allclose(two_moves, wrench_at_keypoint(T_s_k1 @ T_k1_k2, w_s), atol=1e-12)
    # Back to the sensor: the reading itself.
    np.testing.assert_allclose(wrench_at_keypoint(se3.T_inv(T_s_k1), wrench_at_keypoint(T_s_k1, w_s)), w_s, atol=1e-12)


@given(st.integers(0, 2**32 - 1), vec6)
def test_eq1_recovers_the_wrench(seed, f):
    """estimate_wrench_from_joint_torques(J, J^T f) = f for full-rank 6x7 J (up to the 1e-6 damping)."""
    J = np.random.default_rng(seed).normal(size=(6, 7))
    sigma_min = np.linalg.svd(J, compute_uv=False).min()
    assume(sigma_min > 0.05)
    est = estimate_wrench_from_joint_torques(J, J.T @ f)
    # The damping biases it by at most 1e-6 / sigma_min^2 relative.
    np.testing.assert_allclose(est, f, atol=(1e-6 / sigma_min**2) * np.linalg.norm(f) + 1e-12)
    np.testing.assert_allclose(estimate_wrench_from_joint_torques(J, J.T @ f, damping=0.0), f, atol=1e-9)
    # Least squares: a torque J cannot produce (in J's null space) changes nothing.
    null = np.linalg.svd(J)[2][-1]
    np.testing.assert_allclose(estimate_wrench_from_joint_torques(J, J.T @ f + 3.0 * null), est, atol=1e-9)


def test_small_linalg_gives_numpys_bits():
    """``kpam2_data.small_linalg``'s norm and solve, the hot path's, are numpy's own to the bit (contiguous and
    strided vectors; a damped 6x6 system); a singular system raises LinAlgError as numpy's does."""
    from kpam2_data.small_linalg import norm, solve

    rng = np.random.default_rng(3)
    for _ in range(200):
        v = rng.normal(size=9) * 10.0 ** rng.integers(-6, 3)
        for x in (v, v[:3], v[3:], v[::2], v[1::3]):
            assert norm(x).tobytes() == np.float64(np.linalg.norm(x)).tobytes()
        J = rng.normal(size=(6, 7))
        A, b = J @ J.T + 4e-4 * np.eye(6), rng.normal(size=6)
        assert solve(A, b).tobytes() == np.linalg.solve(A, b).tobytes()
    with pytest.warns(RuntimeWarning), pytest.raises(np.linalg.LinAlgError):
        solve(np.zeros((6, 6)), np.ones(6))
