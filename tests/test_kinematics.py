"""Pinocchio (policies.controller) against DART (sim_dart.scene): the controller's model of the arm with
the grasped peg must be the simulator's. Forward kinematics of the hand and of p_peg_end, the keypoint
Jacobian, gravity torques, and eq. (2) (damped least squares) checked with DART's own velocities.
"""

from __future__ import annotations

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.robot import ARM_JOINTS, Q_HOME
from policies.controller import ControllerConfig, JointSpaceController
from sim_dart.catalog import load_categories
from sim_dart.scene import TINY_MASS
from sim_dart.tasks.peg_hole import build_world

N_CONFIGS = 30
GRAVITY = np.array([0.0, 0.0, -9.81])


def _instance(category: str, instance_id: str):
    return next(i for i in load_categories()[category] if i.instance_id == instance_id)


# A grasp of the kind PegHoleTask.sample makes: peg axis against the hand's approach axis, yawed, tilted, offset.
T_HAND_PEG = se3.make_T(np.diag([1.0, -1.0, -1.0]) @ se3.rot_z(0.5) @ se3.so3_exp([0.03, -0.02, 0.0]),
                        [0.0015, -0.001, 0.1034 + 0.05])


@pytest.fixture(scope="module", params=[("printed", "round_20"), ("lego", "brick_2x4")], ids=lambda p: p[1])
def setup(request):
    inst = _instance(*request.param)
    g = inst.geometry
    sim = build_world(inst, se3.make_T(None, [0.5, 0.0, g["depth"]]), T_HAND_PEG, np.array(Q_HOME))
    mass = sim.tool.getMass()
    np.testing.assert_allclose(sim.tool.getLocalCOM(), [0.0, 0.0, g["peg_length"] / 2])
    controller = JointSpaceController(T_HAND_PEG, payload_mass=mass,
                                      T_hand_payload_com=T_HAND_PEG @ se3.make_T(None, [0.0, 0.0, g["peg_length"] / 2]))
    rng = np.random.default_rng(42)
    margin = 0.05
    configs = [rng.uniform(controller.q_lower + margin, controller.q_upper - margin) for _ in range(N_CONFIGS)]
    return sim, controller, [np.array(Q_HOME)] + configs


def _set_dart(sim, q, qd=None):
    robot = sim.robot
    pos = robot.getPositions()
    pos[sim.arm_dofs] = q
    robot.setPositions(pos)
    vel = np.zeros(robot.getNumDofs())
    if qd is not None:
        vel[sim.arm_dofs] = qd
    robot.setVelocities(vel)


def _dart_keypoint_jacobian(sim) -> np.ndarray:
    """DART's [angular; linear] world Jacobian of the peg body origin (= p_peg_end), as [v; w], arm dofs."""
    J = sim.tool.getWorldJacobian(np.zeros(3))[:, sim.arm_dofs]
    return np.vstack([J[3:], J[:3]])


def test_dof_order_is_the_same(setup):
    sim, controller, _ = setup
    assert [sim.robot.getDof(int(i)).getName() for i in sim.arm_dofs] == list(ARM_JOINTS)
    assert tuple(controller.model.names[1:]) == ARM_JOINTS
    robot = sim.robot
    lo = np.array([robot.getDof(int(i)).getPositionLowerLimit() for i in sim.arm_dofs])
    hi = np.array([robot.getDof(int(i)).getPositionUpperLimit() for i in sim.arm_dofs])
    np.testing.assert_allclose(controller.q_lower, lo)
    np.testing.assert_allclose(controller.q_upper, hi)


def test_forward_kinematics_agree(setup):
    sim, controller, configs = setup
    for q in configs:
        _set_dart(sim, q)
        controller.update(q)
        np.testing.assert_allclose(controller.hand_in_world(), sim.hand_in_world(), atol=1e-9)
        np.testing.assert_allclose(controller.keypoint_in_world(), sim.tool_in_world(), atol=1e-9)
        np.testing.assert_allclose(controller.hand_in_world() @ T_HAND_PEG, controller.keypoint_in_world(), atol=1e-12)


def test_keypoint_jacobian_agrees_with_dart(setup):
    sim, controller, configs = setup
    for q in configs:
        _set_dart(sim, q)
        controller.update(q)
        J = controller.keypoint_jacobian()
        assert J.shape == (6, 7)
        np.testing.assert_allclose(J, _dart_keypoint_jacobian(sim), atol=1e-9)
        # The same through DART's split linear / angular Jacobians in world coordinates.
        np.testing.assert_allclose(J[:3], sim.robot.getLinearJacobian(sim.tool, np.zeros(3))[:, sim.arm_dofs], atol=1e-9)
        np.testing.assert_allclose(J[3:], sim.robot.getAngularJacobian(sim.tool)[:, sim.arm_dofs], atol=1e-9)


def test_keypoint_jacobian_matches_finite_differences_of_dart_fk(setup):
    sim, controller, configs = setup
    h = 1e-6
    for q in configs[:6]:
        controller.update(q)
        J = controller.keypoint_jacobian()
        J_fd = np.zeros((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            _set_dart(sim, q + dq)
            Tp = sim.tool_in_world()
            _set_dart(sim, q - dq)
            Tm = sim.tool_in_world()
            J_fd[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            J_fd[3:, i] = se3.so3_log(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-7)


def _tiny_mass_gravity(sim) -> np.ndarray:
    """Gravity torques of the bodies DART gave TINY_MASS (massless URDF frames: panda_link8,
    panda_hand_tcp); they do not exist in the Pinocchio model."""
    robot = sim.robot
    tau = np.zeros(robot.getNumDofs())
    for body in robot.getBodyNodes():
        if body.getMass() == TINY_MASS:
            tau -= robot.getLinearJacobian(body, body.getLocalCOM()).T @ (body.getMass() * GRAVITY)
    return tau[sim.arm_dofs]


def test_gravity_agrees_with_dart_up_to_the_tiny_masses(setup):
    sim, controller, configs = setup
    tiny = {b.getName() for b in sim.robot.getBodyNodes() if b.getMass() == TINY_MASS}
    assert tiny == {"panda_link8", "panda_hand_tcp"}
    for q in configs:
        _set_dart(sim, q)
        g_dart = sim.robot.getGravityForces()[sim.arm_dofs]
        np.testing.assert_allclose(controller.gravity(q), g_dart - _tiny_mass_gravity(sim), atol=1e-9)
        # What those 2 g cost: at most their weight on a 1.2 m lever (~2e-2 N m).
        assert np.abs(controller.gravity(q) - g_dart).max() < 2 * TINY_MASS * 9.81 * 1.2


def test_gravity_agrees_with_dart_raw(setup):
    sim, controller, configs = setup
    for q in configs:
        _set_dart(sim, q)
        np.testing.assert_allclose(controller.gravity(q), sim.robot.getGravityForces()[sim.arm_dofs], atol=5e-6)


def test_payload_is_the_peg(setup):
    """Without the payload the difference to DART is the peg's own weight at its COM."""
    sim, controller, configs = setup
    bare = JointSpaceController(T_HAND_PEG)
    peg = sim.tool
    for q in configs[:5]:
        _set_dart(sim, q)
        tau_peg = -sim.robot.getLinearJacobian(peg, peg.getLocalCOM()).T[sim.arm_dofs] @ (peg.getMass() * GRAVITY)
        np.testing.assert_allclose(controller.gravity(q) - bare.gravity(q), tau_peg, atol=1e-9)


def test_eq2_joint_velocity_produces_the_twist(setup):
    sim, controller, configs = setup
    lam2 = controller.config.dls_damping**2
    rng = np.random.default_rng(7)
    checked = 0
    for q in configs:
        controller.update(q)
        J = controller.keypoint_jacobian()
        sigma_min = np.linalg.svd(J, compute_uv=False).min()
        v = np.concatenate([rng.normal(size=3) * 0.005, rng.normal(size=3) * 0.02])  # 5 mm/s, ~1 deg/s
        qd = controller.twist_to_joint_velocity(J, v)
        assert np.abs(qd).max() < controller.config.max_joint_velocity  # not clamped
        # The minimiser of |J qd - v|^2 + lambda^2 |qd|^2: its gradient vanishes.
        np.testing.assert_allclose(J.T @ (J @ qd - v) + lam2 * qd, 0.0, atol=1e-12)
        # The damping shrinks v at most by lambda^2 / (sigma_min^2 + lambda^2).
        bound = lam2 / (sigma_min**2 + lam2)
        assert np.linalg.norm(J @ qd - v) <= bound * np.linalg.norm(v) + 1e-12
        # In DART, the peg body moving with those joint velocities has the same twist.
        _set_dart(sim, q, qd)
        v_dart = np.concatenate([sim.tool.getLinearVelocity(), sim.tool.getAngularVelocity()])
        np.testing.assert_allclose(v_dart, J @ qd, atol=1e-10)
        if sigma_min > 0.1:  # away from singularities: the twist within a few per cent
            checked += 1
            assert np.linalg.norm(v_dart - v) < 0.05 * np.linalg.norm(v)
    assert checked >= 5
    # Undamped (lambda -> 0) it is exact.
    exact = JointSpaceController(T_HAND_PEG, config=ControllerConfig(dls_damping=1e-9))
    exact.update(np.array(Q_HOME))
    J = exact.keypoint_jacobian()
    v = np.array([0.003, -0.002, -0.004, 0.01, 0.0, -0.02])
    np.testing.assert_allclose(J @ exact.twist_to_joint_velocity(J, v), v, atol=1e-9)


def test_eq2_clamps_uniformly(setup):
    _, controller, _ = setup
    controller.update(np.array(Q_HOME))
    J = controller.keypoint_jacobian()
    v = np.array([0.5, -0.3, 0.2, 2.0, 1.0, -1.5])
    lam2 = controller.config.dls_damping**2
    raw = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), v)
    assert np.abs(raw).max() > controller.config.max_joint_velocity
    qd = controller.twist_to_joint_velocity(J, v)
    assert np.isclose(np.abs(qd).max(), controller.config.max_joint_velocity)
    np.testing.assert_allclose(qd, raw * (controller.config.max_joint_velocity / np.abs(raw).max()), atol=1e-12)


def test_ik_reaches_a_pose_dart_agrees_with(setup):
    sim, controller, _ = setup
    controller.update(np.array(Q_HOME))
    T_target = controller.keypoint_in_world() @ se3.make_T(se3.so3_exp([0.05, -0.03, 0.1]), [0.03, -0.02, -0.05])
    q, ok = controller.ik(np.array(Q_HOME), T_target)
    assert ok
    _set_dart(sim, q)
    np.testing.assert_allclose(sim.tool_in_world(), T_target, atol=1e-5)


def test_eq2_near_a_limit_the_redundant_dof_takes_over_the_joints_motion(setup):
    """With q given, a joint within limit_zone of its limit weighs more in eq. (2)'s norm: the twist is still
    made, and the joint moves towards the limit only a fraction as fast (the start pose of a square peg put
    panda_joint7 0.11 rad from its limit, which the search's tilt reached in 0.8 s)."""
    _, controller, _ = setup
    q = np.array([-0.124, 0.232, 0.25, -2.459, -0.137, 2.661, 2.788])  # that start pose
    controller.update(q)
    J = controller.keypoint_jacobian()
    v = 0.3 * J[:, 6]  # what turning panda_joint7 alone towards its limit at 0.3 rad/s makes
    plain = controller.twist_to_joint_velocity(J, v)
    weighted = controller.twist_to_joint_velocity(J, v, q)
    assert plain[6] > 0.1
    assert 0.0 <= weighted[6] < 0.5 * plain[6]
    np.testing.assert_allclose(J @ weighted, J @ plain, atol=0.02 * np.linalg.norm(v))
    # Clear of every limit the weighting changes nothing, to the bit.
    controller.update(np.array(Q_HOME))
    J = controller.keypoint_jacobian()
    assert controller.limit_weights_inv(np.array(Q_HOME)) is None
    assert np.array_equal(controller.twist_to_joint_velocity(J, v, np.array(Q_HOME)), controller.twist_to_joint_velocity(J, v))
