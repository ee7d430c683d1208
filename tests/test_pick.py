"""Pick-then-insert: the Panda's servoed fingers pick a peg up from the table in real DART contact, the
grasp is judged on the true state, and the trial file carries the pick (or its failure)."""

from __future__ import annotations


import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.mcap_format import read_trial_info
from kpam2_data.robot import TCP_OFFSET
from policies.planning import GraspPlanConfig, top_grasp
from recorders.cli import main as record_main
from recorders.episode import hand_at_home
from recorders.pick import run_pick
from sim_dart.catalog import load_categories
from sim_dart.gripper import GripperConfig
from sim_dart.perception import PerceptionConfig
from sim_dart.tasks.peg_hole import PegHoleConfig, PegHoleTask

EXACT = PerceptionConfig(error=0.0, rotation_error_deg=0.0)


def _setup(category: str, instance_id: str, perception=EXACT, seed=0):
    task = PegHoleTask(PegHoleConfig(pick=True), perception)
    instances = [i for i in load_categories()[category] if i.instance_id == instance_id]
    return task, task.sample(np.random.default_rng(seed), instances, None, hand_at_home(), category)


@pytest.mark.parametrize("category, instance_id", [("printed", "square_28"), ("printed", "round_12"), ("lego", "brick_4x4")])
def test_the_fingers_close_on_the_peg_and_lift_it_where_the_plan_put_them(category, instance_id):
    task, setup = _setup(category, instance_id)
    g = setup.instance.geometry
    picked = run_pick(task, setup, every=10)
    assert picked.outcome is None
    # Both fingers stalled on the peg's faces (a round peg: its diameter), near the middle.
    q1, q2 = picked.finger_positions
    width = g["peg_d"] if g["shape"] == "round" else min(g["peg_x"], g["peg_y"])
    assert abs(q1 + q2 - 2 * GripperConfig().pad_protrusion - width) < 0.0005
    assert abs(q1 - q2) < 0.001
    # Held upright and as planned: held mm of it between the pads, its axis along the hand's.
    T = picked.T_hand_object
    assert np.degrees(np.arccos(abs(T[2, 2]))) < 3.0
    assert np.linalg.norm(T[:2, 3]) < 0.002
    assert abs(T[2, 3] - (TCP_OFFSET + g["peg_length"] - GraspPlanConfig().held)) < 0.002


def test_a_grasp_planned_beside_the_peg_fails_as_grasp_failed():
    task, setup = _setup("printed", "square_20")
    # The top perceived 45 mm off along the hand's x: the fingers close on air.
    T_grasp = top_grasp(setup.peg_top_perceived.T, hand_at_home()[:3, :3], GraspPlanConfig())
    shifted = setup.peg_top_perceived.T.copy()
    shifted[:3, 3] += 0.045 * T_grasp[:3, 0]
    setup.peg_top_perceived = OrientedKeypoint.from_T("p_peg_top", shifted)
    picked = run_pick(task, setup, every=10)
    assert picked.outcome is not None and picked.outcome[0] == "grasp_failed"
    assert "press the peg with 0.0 and 0.0 N" in picked.outcome[1]


def test_a_round_peg_grasped_off_centre_is_welded_where_the_fingers_closed_and_let_go_when_they_open():
    task, setup = _setup("printed", "round_30")
    # The top perceived 4 mm off along both hand axes: the first finger pushes the standing peg across, and
    # the pads hold it off their middle. Held by ODE's point contacts alone, it turned 0.5 degrees and slid
    # 0.9 mm along the pads on the lift; welded once both fingers press it, it stays where they closed.
    T_grasp = top_grasp(setup.peg_top_perceived.T, hand_at_home()[:3, :3], GraspPlanConfig())
    shifted = setup.peg_top_perceived.T.copy()
    shifted[:3, 3] += 0.004 * T_grasp[:3, 0] - 0.004 * T_grasp[:3, 1]
    setup.peg_top_perceived = OrientedKeypoint.from_T("p_peg_top", shifted)
    picked = run_pick(task, setup, every=10)
    assert picked.outcome is None and picked.scene.gripper.weld is not None
    T = picked.T_hand_object
    assert np.degrees(np.arccos(abs(T[2, 2]))) < 0.2
    assert abs(T[0, 3] + 0.004) < 0.0003
    # Opened, the fingers let it fall: the weld goes with them.
    scene, height = picked.scene, picked.scene.tool_in_world()[2, 3]
    scene.gripper.open()
    for _ in range(500):
        scene.step()
    assert scene.gripper.weld is None and scene.tool_in_world()[2, 3] < height - 0.05


def test_the_judge_sees_a_peg_left_on_the_table():
    task, setup = _setup("printed", "square_20")
    picked = run_pick(task, setup, every=10)
    assert picked.outcome is None
    # A pick world built anew with the arm where the lift ended: the peg still on the table, the fingers open.
    scene = task.build_pick(setup, picked.q_arm)
    scene.step()
    reason, detail = task.judge_grasp(scene, picked.T_hand_object)
    assert reason == "grasp_failed" and "0.0 and 0.0 N" in detail


def test_pick_needs_a_task_that_picks_and_a_peg_that_is_not_prefixed(tmp_path):
    assert record_main(["--task", "place", "--pick", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    assert record_main(["--task", "peg_hole", "--category", "usb", "--pick", "--out", str(tmp_path / "b"), "--quiet"]) == 2


@pytest.mark.slow
def test_a_pick_trial_file_holds_the_pick_and_a_failed_pick_is_a_trial_too(tmp_path):
    out = tmp_path / "runs"
    args = ["--task", "peg_hole", "--category", "printed", "--pick", "--time-limit", "2", "--quiet", "--no-table"]
    assert record_main([*args, "--trials", "1", "--seed", "4", "--out", str(out)]) == 0
    (path,) = out.glob("*.mcap")
    assert path.name == "peg_hole_printed_pick_kpam2_s4_0000.mcap"
    info = read_trial_info(path)
    t = info.trial
    assert t["config"]["pick"] is True
    assert set(t["pick"]) == {"finger_positions", "peg_pose_table", "peg_end_table_perceived", "peg_top_perceived"}
    # The perceived grasp is the table detection carried into the hand: its error is the detection's and the pick's.
    assert 0.0 < t["peg_detection_error_m"] < 0.02
    assert info.outcome["reason"] != "grasp_failed" and info.duration > 1.5
    # The pick and the carry are in the file before t = 0: the fingers close on the peg standing where the
    # setup put it, and carry it to where the closed loop finds it in the hand.
    from kpam2_data.trial_arrays import NoTicksError, load_trial
    a = load_trial(path)
    pick = a.pick
    assert pick is not None and pick.object_frame == "p_peg_end_pick" and pick.t[0] < -5.0 and pick.t[-1] < 0.0
    assert np.all(np.diff(pick.t) > 0) and a.t[0] == 0.0
    pose = se3.pose_from_dict
    assert np.allclose(pick.T_world_object[0], pose(t["pick"]["peg_pose_table"]), atol=1e-6)
    assert np.allclose(pick.fingers[0], 0.04) and np.allclose(pick.fingers[-1], t["pick"]["finger_positions"], atol=1e-6)
    T_hand_peg = se3.T_inv(pick.T_world_hand[-1]) @ pick.T_world_object[-1]
    assert np.allclose(T_hand_peg, pose(t["grasp_pose"]), atol=1e-5)
    assert np.linalg.norm(pick.T_world_hand[-1][:3, 3] - a.T_world_hand[0][:3, 3]) < 0.002
    # Same seed, same file, pick included.
    again = tmp_path / "again"
    assert record_main([*args, "--trials", "1", "--seed", "4", "--out", str(again)]) == 0
    assert (again / path.name).read_bytes() == path.read_bytes()
    # The replay draws the fingers where they closed.
    from reports.replay import main as replay_main
    from reports.robot_model import frame_poses, load_panda
    from rrd_helpers import verify
    assert replay_main([str(path), "--out", str(tmp_path / "pick.rrd"), "--quiet"]) == 0
    verify(tmp_path / "pick.rrd")
    # ... and the pick: the peg moves with its recorded pose until t = 0, the one in the hand is drawn only from
    # then on (static, it would be in the hand all along).
    from rrd_helpers import rrd_chunks, static_entities
    rows = rrd_chunks(tmp_path / "pick.rrd")
    assert rows["/world/pick_object"] > 100 and rows["/world/pick_object/peg"] == 1
    assert "/world/robot/panda_hand/p_peg_end/peg" not in static_entities(tmp_path / "pick.rrd")
    q1, q2 = t["pick"]["finger_positions"]
    poses = frame_poses(load_panda(), np.array([t["q_start"]]), ("panda_hand", "panda_leftfinger", "panda_rightfinger"), (q1, q2))
    T_hand = poses["panda_hand"][0]
    assert np.allclose((se3.T_inv(T_hand) @ poses["panda_leftfinger"][0])[1, 3], q1, atol=1e-9)
    assert np.allclose((se3.T_inv(T_hand) @ poses["panda_rightfinger"][0])[1, 3], -q2, atol=1e-9)
    # A 60 mm detection error makes the pick fail; the file is complete and the report counts it.
    failed = tmp_path / "failed"
    assert record_main([*args, "--trials", "1", "--seed", "4", "--perception-error", "60", "--out", str(failed)]) == 0
    (bad,) = failed.glob("*.mcap")
    info = read_trial_info(bad)
    assert info.outcome["reason"] == "grasp_failed" and info.outcome["phase"] == "pick"
    assert "grasp_pose" not in info.trial and "pick" in info.trial
    assert info.message_counts["/pick/joint_states"] > 100  # the failed grasp itself, up to t = 0
    # Its replay is the failed grasp alone: the fingers close beside the peg, which stays on the table.
    assert replay_main([str(bad), "--out", str(tmp_path / "bad.rrd"), "--quiet"]) == 0
    verify(tmp_path / "bad.rrd")
    rows = rrd_chunks(tmp_path / "bad.rrd")
    assert rows["/world/pick_object"] > 100 and "/world/robot/panda_hand/p_peg_end/peg" not in rows
    lost = load_trial(bad, pick_only=True)
    assert len(lost) == 0 and lost.pick.t[-1] == 0.0 and lost.pick.T_world_object[-1][2, 3] < 0.005
    with pytest.raises(NoTicksError):
        load_trial(bad)
    from reports.cli import main as report_main
    assert report_main([str(out), str(failed), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    text = (tmp_path / "report" / "report.md").read_text()
    assert "printed (pick)" in text and "grasp_failed" in text
    assert "could not be decoded" not in text  # no tick by design: nothing to measure, not a damaged file


def test_the_pick_section_counts_grasp_failures_and_blocked_picks_apart_from_the_insertion():
    import pandas as pd
    from reports.summary import pick_then_insert
    rows = [("grasp_failed", "pick"), ("kinematic_failure", "pick"), ("kinematic_failure", "insert"), ("", "hold"),
            ("timeout", "search"), ("", "hold")]
    df = pd.DataFrame([{"task": "peg_hole", "category": "printed (pick)", "agent": "kpam2", "config.pick": True,
                        "status": "failed" if r else "succeeded", "reason": r, "success": not r, "outcome.phase": ph}
                       for r, ph in rows] + [{"task": "peg_hole", "category": "printed", "agent": "kpam2",
                                              "config.pick": False, "status": "failed", "reason": "timeout",
                                              "success": False, "outcome.phase": "search"}])
    table = pick_then_insert(df)
    assert len(table) == 1  # the trials without a pick are not in it
    row = table.iloc[0]
    assert row["#grasp failed/#trial"] == "1/6 (17%)" and row["#pick or carry blocked/#trial"] == "1/6 (17%)"
    assert row["#task failure/#picked (rate)"] == "2/4 (50%)"


def test_the_perceived_axis_is_centred_between_the_fingers_along_their_closing_axis_only():
    from sim_dart.perception import centred_in_fingers
    R = se3.so3_exp(np.array([0.03, -0.02, 0.4]))
    T_axis = se3.make_T(R, [0.004, -0.006, 0.19])  # perceived bottom, 9 cm past the pads, z up the axis
    T_other = T_axis @ se3.make_T(None, [0.03, 0.0, 0.05])
    moved = centred_in_fingers({"p_bottom": T_axis, "p_handle": T_other}, T_axis, [0.031, 0.029], 0.0934)
    o, a = moved["p_bottom"][:3, 3], moved["p_bottom"][:3, 2]
    at_pads = o + (0.0934 - o[2]) / a[2] * a
    assert np.isclose(at_pads[1], 0.001)  # the midpoint of +31 mm and -29 mm
    for name, T in (("p_bottom", T_axis), ("p_handle", T_other)):  # one shift along the hand's y, no turn
        d = moved[name] @ se3.T_inv(T)
        assert np.allclose(d[:3, :3], np.eye(3)) and np.allclose(d[[0, 2], 3], 0.0)
        assert np.isclose(d[1, 3], moved["p_bottom"][1, 3] - T_axis[1, 3])


@pytest.mark.slow
def test_the_eraser_pick_takes_the_eraser_off_the_table_and_wiping_follows(tmp_path):
    """The paper's "detect the whiteboard eraser, pick it up and use it": the fingers take a real eraser body off
    the table by its block or handle, the carry brings it to the wiping start, the closed loop wipes with it; a
    pick that misses is its own failure, counted apart in the report."""
    from kpam2_data.trial_arrays import load_trial

    out = tmp_path / "wipe"
    args = ["--task", "wiping", "--pick", "--quiet", "--no-table"]
    assert record_main([*args, "--trials", "1", "--seed", "11", "--out", str(out)]) == 0
    (path,) = out.glob("*.mcap")
    assert path.name == "wiping_erasers_pick_kpam2_s11_0000.mcap"
    info = read_trial_info(path)
    t = info.trial
    assert t["config"]["pick"] is True and info.outcome["success"] is True  # wiped with the eraser it picked
    assert {"finger_positions", "eraser_pose_table", "held_m", "p_grasp_table_perceived"} <= set(t["pick"])
    a = load_trial(path)
    pick = a.pick
    assert pick.object_frame == "p_center_pick" and pick.t[0] < -5.0
    pose = se3.pose_from_dict
    assert np.allclose(pick.T_world_object[0], pose(t["pick"]["eraser_pose_table"]), atol=1e-6)
    # It left the table in the fingers, felt down, and is held in the hand as the trial's grasp says.
    assert pick.T_world_object[-1][2, 3] > 0.05 and pick.T_world_object[-1][2, 2] > 0.99
    T_hand_eraser = se3.T_inv(pick.T_world_hand[-1]) @ pick.T_world_object[-1]
    assert np.allclose(T_hand_eraser, pose(t["grasp_pose"]), atol=1e-5)
    q1, q2 = t["pick"]["finger_positions"]
    assert 0.0 < q1 < 0.04 and 0.0 < q2 < 0.04 and abs(q1 - q2) < 0.002  # closed on it, centred
    # 60 mm off, the fingers close on air: grasp_failed before t = 0, a complete file, counted apart.
    failed = tmp_path / "failed"
    assert record_main([*args, "--trials", "1", "--seed", "11", "--perception-error", "60", "--out", str(failed)]) == 0
    (bad,) = failed.glob("*.mcap")
    info = read_trial_info(bad)
    assert info.outcome["reason"] == "grasp_failed" and info.outcome["phase"] == "pick"
    from reports.cli import main as report_main
    from reports.summary import PICK_COLUMNS
    assert report_main([str(out), str(failed), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    text = (tmp_path / "report" / "report.md").read_text()
    assert "Picked from the table first" in text and "erasers (pick)" in text and PICK_COLUMNS[2] in text
