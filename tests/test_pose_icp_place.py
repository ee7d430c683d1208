"""The 6-DoF-pose baseline on the mug place: its fits on the depth camera's real capture of the table
(the template's own instance, and mugs of other heights), its seam before the pick, its bad input, and a
real trial's file and replay."""

from __future__ import annotations

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.mcap_format import read_trial_info
from kpam2_data.mug import mug_keypoints
from kpam2_data.robot import Q_HOME
from kpam2_data.trial_arrays import load_trial
from policies.agents import make_agent
from policies.agents.base import AgentError
from policies.agents.pose_icp_place import load_mug_template
from recorders.cli import main as record_main
from recorders.episode import hand_at_home
from recorders.pick import run_pick
from sim_dart.catalog import load_categories
from sim_dart.tasks import make_sim_task
from sim_dart.tasks.place import PlaceConfig

MUGS = {i.instance_id: i for i in load_categories(None, "place")["mugs"]}


def _fit(instance_id: str, seed: int):
    """The task's draws for one instance, the camera's capture before the pick and the baseline's fits."""
    task, instance = make_sim_task("place"), MUGS[instance_id]
    rng = np.random.default_rng(seed)
    setup = task.sample(rng, [instance], instance.split, hand_at_home(), "mugs")
    cloud = task.capture_cloud(task.build_pick(setup, np.array(Q_HOME)), setup, rng)
    agent = make_agent("pose_icp", {}, "place", "mugs")
    estimates = agent.perceive_table(cloud, setup.detections())
    truth = {name: setup.T_world_mug @ T for name, T in mug_keypoints(instance.geometry).items()}
    truth["p_target"] = setup.T_world_target
    errors = {name: se3.T_inv(truth[name]) @ T for name, T in estimates.items()}  # in the true keypoint's frame
    return setup, errors


@pytest.mark.parametrize("seed", [0, 1])
def test_on_the_templates_own_mug_the_fits_beat_the_detections(seed):
    setup, errors = _fit("cup_m", seed)  # the built-in template is cup_m
    for name in ("p_bottom", "p_top", "p_handle", "p_target"):
        assert np.linalg.norm(errors[name][:3, 3]) < 1.0e-3, name
    assert np.linalg.norm(errors["p_bottom"][:3, 3]) < 0.5 * np.linalg.norm(
        setup.detected["p_bottom"].position - setup.T_world_mug[:3, 3])


@pytest.mark.parametrize("instance_id", ["cup_s", "latte"])
def test_a_mug_of_another_height_is_fitted_off_along_its_axis(instance_id):
    """Sec. 4 of kPAM: a template of the wrong size puts its keypoints off. The fit still finds the mug
    (across the axis within a few millimetres, its axis upright), but along the axis it settles anywhere from
    the rims matching to the bottoms matching (seen: both, and between them where the handle pulls), so the
    template's bottom, the keypoint the place is planned for, is off by up to the height difference."""
    _, errors = _fit(instance_id, 0)
    dh = MUGS[instance_id].geometry["height"] - MUGS["cup_m"].geometry["height"]
    # the template's ends: fitted minus true along the true axis (bottom - top = the height difference)
    bottom, top = errors["p_bottom"][2, 3], errors["p_top"][2, 3]
    assert min(0.0, dh) - 0.003 <= bottom <= max(0.0, dh) + 0.003
    assert np.isclose(bottom - top, dh, atol=0.002)
    assert np.hypot(*errors["p_top"][:2, 3]) < 0.004 and np.degrees(np.arccos(errors["p_top"][2, 2])) < 3.0
    assert np.linalg.norm(errors["p_target"][:3, 3]) < 1.0e-3  # the coaster is the template's own


def test_mug_templates_refuse_bad_entries(tmp_path):
    with pytest.raises(AgentError, match="no mug template 'printed'"):
        load_mug_template("printed")  # a peg template
    bad = tmp_path / "t.yaml"
    bad.write_text("m: {kind: mug, radius: 0.03, height: 0.08, handle: {reach: 0.02, span: 0.2, thickness: 0.007, width: 0.01}, coaster: [0.1, 0.1, 0.006]}\n")
    with pytest.raises(AgentError, match="handle must span"):
        load_mug_template("m", str(bad))
    assert record_main(["--task", "place", "--agent", "pose_icp", "--agent-option", "template=nope",
                        "--out", str(tmp_path / "a"), "--quiet"]) == 2


def test_the_template_grasp_that_left_a_finger_on_its_open_limit_holds_the_mug():
    """Trial 1 of seed 7 (train, mug_wide) with the camera straight in front: the grasp planned from the fitted
    template is 2 degrees tilted, and the approach left one finger 1e-15 m over its open limit, where DART's
    servo and the limit's constraint deadlocked it (the fingers stood open, the pick failed with 0 N) until
    ``Gripper.close`` put it back inside."""
    task = make_sim_task("place", PlaceConfig(camera_offset=(0.55, 0.0, 0.50), lying_fraction=0.0))  # standing
    agent = make_agent("pose_icp", {}, "place", "mugs")
    rng = np.random.default_rng(np.random.SeedSequence([7, 1]))
    setup = task.sample(rng, list(MUGS.values()), "train", hand_at_home(), "mugs")
    scene = task.build_pick(setup, np.array(Q_HOME))
    setup.use_estimates(agent.perceive_table(task.capture_cloud(scene, setup, rng), setup.detections()))
    picked = run_pick(task, setup, 10, scene=scene)
    assert picked.outcome is None and np.all(picked.finger_positions < 0.035)


@pytest.mark.slow
def test_a_pose_icp_place_trial_records_its_cloud_and_fits_and_replays_them(tmp_path):
    out = tmp_path / "runs"
    assert record_main(["--task", "place", "--agent", "pose_icp", "--split", "train", "--trials", "1", "--seed", "3",
                        "--time-limit", "15", "--task-option", "lying_fraction=0.0", "--out", str(out), "--quiet"]) == 0
    path = next(out.glob("*.mcap"))
    a = load_trial(path)
    meta = a.info.trial
    assert meta["point_cloud"] and a.cloud is not None and len(a.cloud) > 10_000
    # The cloud is of the table before the pick: the (standing) mug's points stand at its true place on the table.
    T_mug = se3.pose_from_dict(meta["mug_pose_table"])
    near = np.linalg.norm(a.cloud[:, :2] - T_mug[:2, 3], axis=1) < meta["instance"]["radius"] - 0.003
    assert near.sum() > 100 and np.isclose(np.median(a.cloud[near, 2]), meta["instance"]["height"], atol=0.002)
    # The carried keypoint is the template's where the fit put it: the fit's error is recorded, the frames too.
    assert set(meta["estimate_error_m"]) == {"p_bottom", "p_top", "p_handle", "p_target"}
    assert ("world", "p_target_fitted") in a.static_frames and ("world", "p_bottom_table_fitted") in a.static_frames
    assert np.allclose(a.static("world", "p_target_fitted"), se3.pose_from_dict(meta["estimated"]["p_target"]))
    assert a.info.outcome["phase"] in ("place", "hold", "release", "retreat", "settle")
    from reports.replay import main as replay_main
    from rrd_helpers import rrd_chunks, verify
    assert replay_main([str(path), "--out", str(tmp_path / "p.rrd"), "--quiet"]) == 0
    verify(tmp_path / "p.rrd")
    rows = rrd_chunks(tmp_path / "p.rrd")
    assert rows["/world/camera_points"] >= 1 and rows["/world/p_target_fitted/template"] >= 1
    assert rows["/world/p_bottom_table_fitted/template_body"] >= 1
    assert rows["/world/robot/panda_hand/p_bottom_perceived/template_handle"] >= 1
    assert read_trial_info(path).status in ("success", "failed")
