"""The 6-DoF-pose baseline (agent ``pose_icp``, paper Table II) on real trials: the depth camera's cloud
reaches it and the file, its keypoint-initialised fits find the template's own instance better than the
keypoint detections do, a plan made for a template shallower than the hole ends short (the task's
``kinematic_failure``), and Table II counts it beside the other agents."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.mcap_format import read_messages, read_trial_info
from kpam2_data.state import KeypointObservation
from policies.agents import make_agent
from policies.agents.pose_icp import Plan
from policies.planning import aligned_rotation
from recorders.cli import main as record_main
from recorders.episode import TrialConfig, set_up, settle_and_tare, start_agent
from recorders.recorder import Recorder
from reports.replay import replay_trial
from reports.summary import table_two
from rrd_helpers import rrd_chunks, verify
from sim_dart.catalog import load_categories

# The printed template (square_20) with 2 mm of play: wide enough that the fits' errors (measured: under
# 1 mm across, a few mm along the axis) let the peg in, so the plan's depth decides.
LOOSE = """categories:
  printed:
    friction: 0.4
    clearance: 0.002
    instances:
      - {id: square_20, shape: square, side: 0.020, length: 0.080, depth: 0.030, split: train}
"""


def _started(category: str, seed: int, index: int):
    """A pose_icp trial's episode at t = 0, its agent reset as the trial loop resets it, and that observation."""
    instances = load_categories(None, "peg_hole")[category]
    config = TrialConfig(task="peg_hole", category=category, agent="pose_icp", split="train")
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    ep = set_up(config, instances, rng)
    tare = settle_and_tare(ep, config.settle_steps)
    reading = ep.sensors.read(ep.actuation.tau_cmd)
    ep.controller.update(reading.q)
    return ep, start_agent(ep, ep.observe(0.0, reading, tare), Recorder(), rng)


def _lateral_mm(T: np.ndarray, T_true: np.ndarray) -> float:
    return 1000 * float(np.linalg.norm((se3.T_inv(T_true) @ T)[:2, 3]))


@pytest.mark.parametrize("index", [0, 4, 5])  # the printed train trials of seed 1100 that drew square_20
def test_the_fits_find_the_templates_own_instance_closer_than_the_detections(index):
    ep, obs = _started("printed", 1100, index)
    assert ep.setup.instance.instance_id == "square_20"
    agent = ep.agent
    T_nw = ep.nominal.T_nominal_world
    T_hole, T_end = T_nw @ ep.setup.T_world_hole, T_nw @ ep.scene.tool_in_world()
    hole_fit, hole_seen = (_lateral_mm(T, T_hole) for T in (agent.T_fitted["p_hole_top"], obs["p_hole_top"].T))
    peg_fit, peg_seen = (_lateral_mm(T, T_end) for T in (agent.T_fitted["p_peg_end"], obs["p_peg_end"].T))
    assert hole_fit < 1.0 and hole_fit < hole_seen / 2, (hole_fit, hole_seen)
    # and in height: the fixture's top face is in the hole's cloud (a segmentation that cut it off: 6-12 mm)
    assert abs((se3.T_inv(T_hole) @ agent.T_fitted["p_hole_top"])[2, 3]) < 0.001
    assert peg_fit < 1.0 and peg_fit < peg_seen / 2, (peg_fit, peg_seen)


@pytest.fixture(scope="module")
def shallow_trials(tmp_path_factory) -> Path:
    """Two pose_icp trials on the loose square_20 hole (30 mm deep) with a template 12 mm deep."""
    out = tmp_path_factory.mktemp("pose_icp")
    objects, templates = out / "loose.yaml", out / "templates.yaml"
    objects.write_text(LOOSE)
    templates.write_text("printed: {shape: square, side: 0.020, length: 0.080, depth: 0.012, clearance: 0.002}\n")
    assert record_main(["--task", "peg_hole", "--category", "printed", "--agent", "pose_icp", "--objects", str(objects),
                        "--agent-option", f"templates={templates}", "--trials", "2", "--seed", "0", "--quiet",
                        "--no-table", "--no-sensor-noise", "--out", str(out / "runs")]) == 0
    return out / "runs"


def test_a_plan_for_a_shallower_template_ends_short_of_the_hole_a_kinematic_failure(shallow_trials):
    files = sorted(shallow_trials.glob("*.mcap"))
    assert len(files) == 2
    for f in files:
        info = read_trial_info(f)
        o = info.outcome
        # The plan puts the template's end 0.9 x 12 mm deep; the success depth is 0.8 x 30 mm.
        assert o["reason"] == "kinematic_failure", o
        assert o["phase"] == "hold" and "ended its planned motion with the peg tip" in o["detail"] and "deep" in o["detail"]
        assert 0.005 < o["insertion_depth"] < 0.02, o  # in the hole, well short of 24 mm
        assert info.trial["agent_config"]["template"] == "printed"


def test_the_cloud_the_agent_fitted_is_in_the_file(shallow_trials):
    f = sorted(shallow_trials.glob("*.mcap"))[0]
    assert read_trial_info(f).trial["point_cloud"] is True
    clouds = list(read_messages(f, "/camera/points"))
    assert len(clouds) == 1
    _topic, t, msg = clouds[0]
    assert t == 0.0 and msg.header.frame_id == "world" and msg.point_step == 12
    xyz = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(-1, 3)
    assert len(xyz) == msg.width > 10_000
    # The camera sees the table (z = 0) and the fixture's top (the hole depth, 30 mm) around the hole.
    hole = np.array(read_trial_info(f).trial["hole_pose"]["position"])
    near = np.linalg.norm(xyz[:, :2] - hole[:2], axis=1) < 0.05
    assert np.abs(np.median(xyz[near, 2]) - hole[2]) < 0.002


def test_the_replay_draws_the_cloud_and_the_template_where_the_fits_put_it(shallow_trials, tmp_path):
    f = sorted(shallow_trials.glob("*.mcap"))[0]
    out = replay_trial(f, tmp_path / "pose.rrd", progress=False).output
    verify(out)
    rows = rrd_chunks(out)
    for entity in ("/world/camera_points", "/world/p_hole_top_fitted/template",
                   "/world/robot/panda_hand/p_peg_end_fitted/template", "/world/robot/panda_hand/p_peg_end/peg"):
        assert rows[entity] >= 1, (entity, sorted(rows))


def test_aligned_rotation_turns_a_square_by_the_nearest_quarter_and_a_round_axis_only():
    R_hole = se3.rot_z(0.2)
    R_end = se3.rot_z(0.2 + np.deg2rad(80)) @ se3.so3_exp([0.02, 0.0, 0.0])
    square = aligned_rotation(R_end, R_hole, 4)
    assert np.allclose(square, R_hole @ se3.rot_z(np.pi / 2))
    assert np.allclose(aligned_rotation(R_end, R_hole, 2), R_hole)
    round_ = aligned_rotation(R_end, R_hole, 0)
    assert np.allclose(round_[:, 2], R_hole[:, 2])
    assert np.linalg.norm(se3.so3_log(round_ @ R_end.T)) == pytest.approx(0.02, abs=1e-9)


def test_the_plan_runs_its_segments_at_their_speeds_and_its_twist_is_their_derivative():
    T0 = np.eye(4)
    T1 = se3.make_T(se3.rot_z(0.3), [0.02, 0.0, 0.0])
    T2 = se3.make_T(se3.rot_z(0.3), [0.02, 0.0, -0.03])
    plan = Plan([T0, T1, T2], [0.02, 0.01], turn_rate=0.3, min_time=0.01)
    assert plan.durations == pytest.approx([1.0, 3.0])  # the turn (0.3 rad at 0.3 rad/s) and 3 cm at 1 cm/s
    dt = 1e-4
    for t in (0.3, 2.5):
        (T_a, twist, _), (T_b, _, _) = plan.at(t), plan.at(t + dt)
        assert np.allclose((T_b[:3, 3] - T_a[:3, 3]) / dt, twist[:3], atol=1e-6)
        assert np.allclose(se3.so3_log(T_b[:3, :3] @ T_a[:3, :3].T) / dt, twist[3:], atol=1e-6)
    T_end, twist_end, k = plan.at(10.0)
    assert np.allclose(T_end, T2) and not twist_end.any() and k == 2


def test_the_agent_needs_its_cloud_and_a_known_template(capsys):
    agent = make_agent("pose_icp", {}, "peg_hole", "printed")
    obs = KeypointObservation(0.0, {n: OrientedKeypoint.from_T(n, np.eye(4)) for n in ("p_peg_end", "p_hole_top")},
                              np.zeros(6))
    with pytest.raises(ValueError, match="no point cloud"):
        agent.reset(obs)
    code = record_main(["--task", "peg_hole", "--category", "printed", "--agent", "pose_icp", "--agent-option",
                        "template=mug", "--trials", "1", "--out", "/tmp/unused-kpam2-pose-icp"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no template 'mug'" in err[0] and "template=NAME" in err[0]
    code = record_main(["--task", "wiping", "--agent", "pose_icp", "--trials", "1", "--out", "/tmp/unused-kpam2-pose-icp"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "does not serve task 'wiping'" in err[0]


def test_table_two_sets_every_agent_beside_the_one_that_stopped_or_failed_kinematically():
    rows = [("pose_icp", "safety_stop"), ("pose_icp", "kinematic_failure"), ("pose_icp", ""), ("pose_icp", "joint_limit"),
            ("kpam2", ""), ("kpam2", "timeout")]
    df = pd.DataFrame([{"task": "peg_hole", "category": "printed", "agent": a, "status": "failed" if r else "succeeded",
                        "reason": r, "success": not r} for a, r in rows]
                      + [{"task": "peg_hole", "category": "lego", "agent": "kpam2", "status": "failed",
                          "reason": "timeout", "success": False}])
    two = table_two(df).set_index("agent")
    assert list(two.index) == ["kpam2", "pose_icp"]  # lego had no stop and no kinematic failure
    assert two.loc["pose_icp", "#safety stop/#trial"] == "1/4 (25%)"
    assert two.loc["pose_icp", "#kinematic failure/#trial"] == "2/4 (50%)"
    assert two.loc["kpam2", "#safety stop/#trial"] == "0/2 (0%)" and two.loc["kpam2", "#failure/#trial"] == "1/2 (50%)"
