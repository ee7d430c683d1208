"""Eq. (1) and the virtual sensor against DART's contacts.

The arm (JointVelocityDriver, the simulated joint impedance servo) holds the peg just above the
fixture's top surface, beside the hole; the controller commands a downward keypoint twist until the
peg presses on the surface, then a zero twist (the servo keeps pressing: its reference is below the
surface) and the world settles. Then three measurements of the same contact must agree:

- the contact wrench on the peg about p_peg_end summed from DART's contacts (world axes);
- eq. (1): estimate_wrench_from_joint_torques(J_keypoint, tau_ext), tau_ext = the arm's generalized
  constraint forces (Sensors.true_external_torque), J from Pinocchio (world axes at the keypoint);
- the virtual sensor: wrench_at_keypoint(T_hand_peg, wrist F/T - tool weight), rotated to world axes.

Sign found: with tau_ext = J^T F (DART's constraint forces on the arm) eq. (1) returns the wrench the
*environment applies to the peg* (fz > 0 when pressing down), the same convention as the virtual sensor
(kpam2_data.state). That is minus "the wrench applied by the robot at the keypoint" which
kpam2_data.wrench.estimate_wrench_from_joint_torques's docstring promises.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.robot import Q_HOME
from kpam2_data.wrench import estimate_wrench_from_joint_torques, wrench_at_keypoint
from policies.controller import JointSpaceController
from sim_dart.driver import JointVelocityDriver
from sim_dart.catalog import load_categories
from sim_dart.sensors import SensorNoise, Sensors
from sim_dart.tasks.peg_hole import build_world

GRAVITY = np.array([0.0, 0.0, -9.81])
T_HAND_PEG = se3.make_T(np.diag([1.0, -1.0, -1.0]) @ se3.rot_z(0.3), [0.001, -0.0005, 0.1034 + 0.045])


@dataclass(frozen=True)
class Scenario:
    category: str
    instance_id: str
    offset: tuple  # tip position above the hole frame before the descent (m)
    tilt: tuple  # rotation vector of the peg against the hole (rad)
    descent: float  # s at 5 mm/s


SCENARIOS = {
    "square_flat": Scenario("printed", "square_20", (0.026, 0.0, 0.001), (0.0, 0.0, 0.0), 0.7),
    "round_tilted": Scenario("printed", "round_20", (-0.004, 0.022, 0.003), (0.14, 0.0, 0.0), 1.0),
    "brick_tilted_yawed": Scenario("lego", "brick_2x4", (0.03, 0.004, 0.003), (0.0, -0.1, 0.4), 1.0),
}


@dataclass
class Pressed:
    contact: np.ndarray  # contact wrench on the peg about p_peg_end, world axes, from DART's contacts
    n_contacts: int
    others: int  # contacts not involving the peg
    tau_ext: np.ndarray
    J: np.ndarray  # Pinocchio keypoint Jacobian (LOCAL_WORLD_ALIGNED)
    J_dart: np.ndarray
    wrist: np.ndarray  # true wrist F/T reading (hand frame)
    tare: np.ndarray  # wrist reading before contact
    weight_hand: np.ndarray  # the peg's weight as the wrist reads it now
    T_world_peg: np.ndarray
    peg_speed: float


def _contact_wrench_on_peg(sim) -> tuple[np.ndarray, int, int]:
    peg_shape = sim.tool.getShapeNode(0).getName()
    p_kp = sim.tool_in_world()[:3, 3]
    F, n, others = np.zeros(6), 0, 0
    for c in sim.world.getLastCollisionResult().getContacts():
        names = (c.collisionObject1.getShapeFrame().getName(), c.collisionObject2.getShapeFrame().getName())
        if peg_shape not in names:
            others += 1
            continue
        # DART: contact.force acts on collisionObject1 (normal points from object 2 to object 1).
        f = np.asarray(c.force) if names[0] == peg_shape else -np.asarray(c.force)
        F[:3] += f
        F[3:] += np.cross(np.asarray(c.point) - p_kp, f)
        n += 1
    return F, n, others


def _press(s: Scenario) -> Pressed:
    inst = next(i for i in load_categories()[s.category] if i.instance_id == s.instance_id)
    g = inst.geometry
    T_world_hole = se3.make_T(se3.rot_z(0.2), [0.5, 0.05, g["depth"]])
    mass_com = T_HAND_PEG @ se3.make_T(None, [0.0, 0.0, g["peg_length"] / 2])
    area = np.pi * (g["peg_d"] / 2) ** 2 if g["shape"] == "round" else g["peg_x"] * g["peg_y"]
    mass = inst.density * area * g["peg_length"]
    controller = JointSpaceController(T_HAND_PEG, payload_mass=mass, T_hand_payload_com=mass_com)
    q, ok = controller.ik(np.array(Q_HOME), T_world_hole @ se3.make_T(se3.so3_exp(s.tilt), s.offset))
    assert ok
    sim = build_world(inst, T_world_hole, T_HAND_PEG, q)
    assert np.isclose(sim.tool.getMass(), mass)
    driver = JointVelocityDriver(sim)
    sensors = Sensors(sim, SensorNoise.off(), np.random.default_rng(0))
    for _ in range(50):
        driver.apply()
        sim.step()
    assert _contact_wrench_on_peg(sim)[1] == 0, "the peg must start clear of the fixture"
    tare = sensors.true_wrist_wrench()
    n_descent = int(round(s.descent / sim.world.getTimeStep()))
    for k in range(n_descent + 500):
        controller.update(sim.arm_positions())
        twist = np.array([0.0, 0.0, -0.005, 0.0, 0.0, 0.0]) if k < n_descent else np.zeros(6)
        driver.command(controller.twist_to_joint_velocity(controller.keypoint_jacobian(), twist))
        driver.apply()
        sim.step()
    contact, n, others = _contact_wrench_on_peg(sim)
    controller.update(sim.arm_positions())
    J_dart = sim.tool.getWorldJacobian(np.zeros(3))[:, sim.arm_dofs]
    R_world_hand = sim.hand_in_world()[:3, :3]
    f_weight = R_world_hand.T @ (mass * GRAVITY)
    weight_hand = np.concatenate([f_weight, np.cross(mass_com[:3, 3], f_weight)])
    return Pressed(contact, n, others, sensors.true_external_torque(), controller.keypoint_jacobian(),
                   np.vstack([J_dart[3:], J_dart[:3]]), sensors.true_wrist_wrench(), tare, weight_hand,
                   sim.tool_in_world(), float(np.linalg.norm(sim.tool.getLinearVelocity())))


@pytest.fixture(scope="module", params=list(SCENARIOS), ids=list(SCENARIOS))
def pressed(request) -> Pressed:
    return _press(SCENARIOS[request.param])


def test_the_peg_presses_on_the_surface_and_settles(pressed):
    assert pressed.n_contacts >= 1 and pressed.others == 0
    assert 2.0 < pressed.contact[2] < 30.0  # the surface pushes the peg up
    assert pressed.peg_speed < 1e-3
    # Same kinematics on both sides (else nothing below means anything).
    np.testing.assert_allclose(pressed.J, pressed.J_dart, atol=1e-9)


def test_external_torque_is_J_transpose_of_the_contact_wrench(pressed):
    """Sensors.true_external_torque (DART's constraint forces on the arm) = J^T F_contact_on_peg."""
    np.testing.assert_allclose(pressed.tau_ext, pressed.J.T @ pressed.contact, atol=1e-4)
    assert np.linalg.norm(pressed.tau_ext) > 0.5


def test_eq1_recovers_the_contact_wrench_on_the_peg(pressed):
    est = estimate_wrench_from_joint_torques(pressed.J, pressed.tau_ext)
    np.testing.assert_allclose(est[:3], pressed.contact[:3], atol=0.01)  # N (measured: 1e-4, the 1e-6 damping)
    np.testing.assert_allclose(est[3:], pressed.contact[3:], atol=1e-3)  # N m
    # The sign: the environment's wrench on the peg (fz > 0 when pressing down), not the robot's on it.
    assert est[2] > 2.0
    assert np.linalg.norm(est + pressed.contact) > 1.0


def test_virtual_sensor_is_the_contact_wrench_at_the_keypoint(pressed):
    R_world_peg = pressed.T_world_peg[:3, :3]
    # Weight removed at the current pose: the same physical wrench as DART's contacts.
    w_kp = wrench_at_keypoint(T_HAND_PEG, pressed.wrist - pressed.weight_hand)
    np.testing.assert_allclose(se3.rotate_6(R_world_peg, w_kp), pressed.contact, atol=1e-4)
    # Tared before contact, as a trial does: the hand has tilted a little since, within 0.01 N.
    w_tared = wrench_at_keypoint(T_HAND_PEG, pressed.wrist - pressed.tare)
    np.testing.assert_allclose(se3.rotate_6(R_world_peg, w_tared), pressed.contact, atol=0.01)
    # In the keypoint's own axes (what a nominal-frame agent gets, up to the nominal rotation):
    # pressing down along the peg axis reads fz > 0.
    assert w_kp[2] > 2.0


def test_tare_is_the_tool_weight_at_rest():
    s = SCENARIOS["square_flat"]
    inst = next(i for i in load_categories()[s.category] if i.instance_id == s.instance_id)
    g = inst.geometry
    sim = build_world(inst, se3.make_T(None, [0.5, 0.0, g["depth"]]), T_HAND_PEG, np.array(Q_HOME))
    driver = JointVelocityDriver(sim)
    sensors = Sensors(sim, SensorNoise.off(), np.random.default_rng(0))
    for _ in range(20):
        driver.apply()
        sim.step()
    m, com = sim.tool.getMass(), (T_HAND_PEG @ se3.make_T(None, [0, 0, g["peg_length"] / 2]))[:3, 3]
    f = sim.hand_in_world()[:3, :3].T @ (m * GRAVITY)
    np.testing.assert_allclose(sensors.true_wrist_wrench(), np.concatenate([f, np.cross(com, f)]), atol=1e-4)
    # No contact, no external torque.
    np.testing.assert_allclose(sensors.true_external_torque(), 0.0, atol=1e-9)


@pytest.mark.slow
def test_a_trial_can_run_on_eq1_from_the_joint_torques(tmp_path):
    """``kpam2-record --sensor joint_torque``: the agent's virtual sensor is eq. (1) on the tared external
    joint torques. From its file alone: with J recomputed by Pinocchio from the logged joint positions and the
    perceived keypoint, the logged keypoint wrench is eq. (1) of the logged external torques less eq. (1) of
    one constant tare, to rounding; a default (wrist F/T) trial's is not. The trial's config says which sensor
    drove it; a default trial's names none."""
    from kpam2_data.mcap_format import read_trial_info
    from kpam2_data.trial_arrays import load_trial
    from recorders.cli import main

    args = ["--category", "printed", "--agent", "kpam2", "--trials", "1", "--seed", "2", "--time-limit", "8",
            "--quiet", "--no-table"]
    assert main([*args, "--sensor", "joint_torque", "--out", str(tmp_path / "jt")]) == 0
    assert main([*args, "--out", str(tmp_path / "ft")]) == 0
    (jt,), (ft,) = (sorted((tmp_path / d).glob("*.mcap")) for d in ("jt", "ft"))
    assert read_trial_info(jt).trial["config"]["sensor"] == "joint_torque"
    assert "sensor" not in read_trial_info(ft).trial["config"]
    residual = {name: _eq1_residual(load_trial(path)) for name, path in (("jt", jt), ("ft", ft))}
    assert residual["jt"] < 1e-6 and residual["ft"] > 0.05, residual  # N


def _eq1_residual(a) -> float:
    """N: the largest misfit of ``kp_world_k = eq1(J_k, tau_ext_k) - eq1(J_k, tare)`` over the ticks, the tare
    (7 joint torques) fitted by least squares; ``eq1(J, x)`` is linear in ``x``."""
    R = a.static_frames[("world", "nominal")][:3, :3]
    controller = JointSpaceController(a.static_frames[("panda_hand", "p_peg_end_perceived")])
    rows, rhs = [], []
    for q, tau, w in zip(a.q, a.tau_ext, a.wrench_keypoint):
        controller.update(q)
        J = controller.keypoint_jacobian()
        M = np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), J)  # eq1(J, x) = M x
        rows.append(M)
        rhs.append(M @ tau - se3.rotate_6(R, w))
    A, b = np.concatenate(rows), np.concatenate(rhs)
    tare, *_ = np.linalg.lstsq(A, b, rcond=None)
    return float(np.max(np.abs((A @ tare - b).reshape(-1, 6)[:, :3])))
