"""Mugs that start lying on their side: the rest pose against DART, the lying grasp's geometry, a real pick
(welded, and the wrist reading the weld's load), and a whole trial from the table to upright on the coaster."""

from __future__ import annotations

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.mug import handle_boxes, lying_pose, lying_roll, mug_geometry
from kpam2_data.robot import Q_HOME, TCP_OFFSET
from kpam2_data.trial_arrays import load_trial
from policies.controller import JointSpaceController
from policies.planning import (GraspPlanConfig, lying_grasp, pick_and_carry_margin, pick_legs, plan_grasp, servo_rollout,
                               top_grasp)
from recorders.episode import hand_at_home
from recorders.pick import HandMotion, PickConfig, run_pick
from sim_dart.catalog import load_categories
from sim_dart.gripper import finger_wrench
from sim_dart.perception import PerceptionConfig
from sim_dart.tasks.place import PlaceConfig, PlaceTask

MUGS = load_categories(None, "place")["mugs"]
ESPRESSO = next(i for i in MUGS if i.instance_id == "espresso")  # its handle ends 12.5 mm from the rim


def _corners(g: dict, T_world_bottom: np.ndarray) -> np.ndarray:
    out = []
    for size, T in handle_boxes(g):
        for s in np.array(np.meshgrid(*[[-0.5, 0.5]] * 3)).reshape(3, -1).T:
            out.append((T_world_bottom @ T @ np.append(s * size, 1.0))[:3])
    return np.array(out)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_lying_mug_rests_on_its_body_and_its_handle_bar_as_lying_roll_says(side):
    g = mug_geometry(0.027, 0.09, 0.022, 0.05, 0.007, 0.014)
    T = lying_pose(g, (0.4, -0.3), 0.7, side)
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0) and abs(T[2, 2]) < 1e-12  # the axis horizontal
    assert np.isclose(T[2, 3], g["radius"]) and np.isclose(_corners(g, T)[:, 2].min(), 0.0, atol=1e-12)
    # The handle below the horizontal by lying_roll, on the side asked for (seen from above along the axis).
    assert np.isclose(np.arcsin(-T[2, 0]), lying_roll(g))
    assert np.sign(np.cross(T[:3, 2], T[:3, 0])[2]) == side
    centre = T[:3, 3] + T[:3, 2] * g["height"] / 2
    assert np.allclose(centre[:2], [0.4, -0.3])


def test_in_dart_a_lying_mug_put_down_so_stays_there_its_handle_holding_it():
    task = PlaceTask(PlaceConfig(lying_fraction=1.0), PerceptionConfig(error=0.0, rotation_error_deg=0.0))
    setup = task.sample(np.random.default_rng(3), [ESPRESSO], None, hand_at_home(), "mugs")
    assert setup.lying
    scene = task.build_pick(setup, np.array(Q_HOME))
    for _ in range(1000):
        scene.world.step()
    T = scene.tool_in_world()
    assert np.linalg.norm(T[:3, 3] - setup.T_world_mug[:3, 3]) < 0.0005
    assert np.degrees(np.linalg.norm(se3.so3_log(T[:3, :3] @ setup.T_world_mug[:3, :3].T))) < 0.5
    # The handle's mass is what holds it: the centre of mass lies off the axis towards the handle.
    assert scene.tool.getLocalCOM()[0] > 0.001


def test_the_lying_grasp_leans_towards_the_bottom_with_the_fingers_across_the_axis():
    g = ESPRESSO.geometry
    T_bottom = lying_pose(g, (0.4, -0.3), 2.0, 1.0)
    T_top = T_bottom @ se3.make_T(None, [0.0, 0.0, g["height"]])
    config = GraspPlanConfig()
    R_home = hand_at_home()[:3, :3]
    T = lying_grasp(T_top, R_home, config)
    axis, z, across = T_top[:3, 2], T[:3, 2], T[:3, 1]
    assert abs(across @ axis) < 1e-9 and abs(across[2]) < 1e-9  # the fingers close across the axis, level
    assert np.isclose(np.degrees(np.arccos(-z[2])), config.lying_tilts_deg[0]) and z @ axis < 0
    tcp = T[:3, 3] + TCP_OFFSET * z
    assert np.allclose(tcp, T_top[:3, 3] - config.lying_inset * axis - [0.0, 0.0, config.lying_below])
    assert np.allclose(plan_grasp(T_top, R_home, config), T)
    T_standing = se3.make_T(None, [0.4, -0.3, 0.06])
    assert np.allclose(plan_grasp(T_standing, R_home, config), top_grasp(T_standing, R_home, config))
    # With the carry (the bottom on the table, its start) and the arm, the lean and finger order whose pick and
    # carry, as the servo runs them, stay furthest off the joints' limits: here the first lean's order nearest
    # home takes a joint within 0.02 rad of its limit, the chosen one stays 0.5 rad off them all.
    T_bottom = lying_pose(g, (0.4, -0.3), -1.5, 1.0)
    T_top = T_bottom @ se3.make_T(None, [0.0, 0.0, g["height"]])
    T_target = se3.make_T(se3.rot_z(0.3), [0.5, 0.07, 0.006])
    carry, q0 = (T_bottom, se3.make_T(None, [0.0, 0.0, 0.03]) @ T_target, T_target), np.array(Q_HOME)
    assert pick_and_carry_margin(lying_grasp(T_top, R_home, config), q0, carry, config) < 0.02
    T = lying_grasp(T_top, R_home, config, carry, q0)
    assert pick_and_carry_margin(T, q0, carry, config) > 0.5


def test_a_lying_mug_is_picked_at_its_rim_welded_and_the_wrist_reads_its_weight():
    task = PlaceTask(PlaceConfig(lying_fraction=1.0))  # 5 mm detections
    setup = task.sample(np.random.default_rng(11), [ESPRESSO], None, hand_at_home(), "mugs")
    picked = run_pick(task, setup, every=10)
    assert setup.lying and picked.outcome is None
    # The planner's rollout of the servo on the kinematics alone ends where the servo on the physics did.
    plan, q_home = PickConfig().plan, np.array(Q_HOME)
    T_grasp = plan_grasp(setup.grasp_keypoint().T, hand_at_home()[:3, :3], plan, setup.carry_poses(), q_home)
    q, _ = servo_rollout(JointSpaceController(np.eye(4)), q_home, pick_legs(T_grasp, plan), plan)
    assert np.abs(q - picked.q_arm).max() < 0.005
    scene = picked.scene
    assert scene.gripper.welded
    HandMotion(scene, JointSpaceController(np.eye(4)), 10).hold(0.3)  # still, in the air
    T_hand, T_mug = scene.hand_in_world(), scene.tool_in_world()
    assert T_mug[2, 3] > 0.05
    m, com = scene.tool.getMass(), np.asarray(scene.tool.getCOM())
    weight = np.array([0.0, 0.0, -9.81 * m])
    expected = np.concatenate([T_hand[:3, :3].T @ weight, T_hand[:3, :3].T @ np.cross(com - T_hand[:3, 3], weight)])
    assert np.allclose(scene.gripper.held_wrench(T_hand), expected, atol=0.02)
    # The weld carries what the pads' friction no longer needs to: their contacts alone miss the load.
    assert not np.allclose(finger_wrench(scene.world, T_hand), expected, atol=0.2)
    scene.gripper.open()
    assert not scene.gripper.welded


@pytest.mark.slow
def test_a_lying_mug_goes_from_the_table_upright_onto_the_coaster(tmp_path, record_first):
    path = record_first(tmp_path / "runs", "success", ["--task", "place", "--split", "train", "--time-limit", "20",
                                                        "--task-option", "lying_fraction=1.0"])
    a = load_trial(path)
    assert a.info.trial["mug_start"] == "lying"
    # On the table it lay on its side (the pick's first sample), at the end it stands on the coaster.
    assert abs(a.pick.T_world_object[0][2, 2]) < 0.05
    T_target = a.static("world", "p_target")
    p = np.array([a.truth_of(k)[-1] for k in ("mug_x", "mug_y", "mug_z")])
    q = np.array([a.truth_of(k)[-1] for k in ("mug_qx", "mug_qy", "mug_qz", "mug_qw")])
    assert np.hypot(*(p[:2] - T_target[:2, 3])) < 0.01 and abs(p[2] - T_target[2, 3]) < 0.002
    assert se3.T_from_pos_quat(p, q)[2, 2] > np.cos(np.deg2rad(10.0))
    assert a.truth_of("held")[-1] == 0.0 and a.wrench_keypoint[:, 2].max() > 2.0
