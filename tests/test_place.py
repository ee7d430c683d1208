"""The mug place task: the mug's shapes, the place judge on constructed end states, and real trials (pick,
carry, the agent's place, the runner's release) checked against the true geometry in the file."""

from __future__ import annotations

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.mcap_format import read_trial_info
from kpam2_data.mug import handle_boxes, mug_geometry, mug_keypoints, upright_angle
from kpam2_data.state import KeypointObservation
from kpam2_data.trial_arrays import load_trial
from recorders.cli import main as record_main
from sim_dart.catalog import load_categories
from sim_dart.tasks import Evaluation
from sim_dart.tasks.place import PlaceConfig, PlaceSetup, PlaceTask


def test_the_handle_is_a_c_on_the_plus_x_side_and_p_handle_on_its_bar():
    g = mug_geometry(0.03, 0.09, 0.025, 0.05, 0.007, 0.014)
    corners = []
    for size, T in handle_boxes(g):
        for sx in (-0.5, 0.5):
            for sz in (-0.5, 0.5):
                corners.append(T[:3, 3] + np.array([sx * size[0], 0.0, sz * size[2]]))
    corners = np.array(corners)
    assert corners[:, 0].min() < g["radius"] and abs(corners[:, 0].max() - (g["radius"] + g["handle_reach"])) < 1e-12
    assert np.isclose(corners[:, 2].max() - corners[:, 2].min(), g["handle_span"])
    p = mug_keypoints(g)["p_handle"][:3, 3]
    assert np.isclose(p[0], g["radius"] + g["handle_reach"] - g["handle_thickness"] / 2) and np.isclose(p[2], 0.045)
    with pytest.raises(ValueError):
        mug_geometry(0.03, 0.09, 0.025, 0.10, 0.007, 0.014)  # a handle longer than the mug


def _end(T_world_mug: np.ndarray, speed: float = 0.0):
    task = PlaceTask(PlaceConfig())
    instance = load_categories(None, "place")["mugs"][0]
    setup = PlaceSetup(instance, np.eye(4), {}, {}, 0.2, np.eye(4), np.eye(4), T_world_target=se3.make_T(None, [0.5, 0.1, 0.006]),
                       released_at=1.0)
    p, q = se3.T_to_pos_quat(T_world_mug)
    truth = dict(zip(("mug_x", "mug_y", "mug_z", "mug_qx", "mug_qy", "mug_qz", "mug_qw"), [*p, *q]))
    task._speed = speed
    return task.end(setup, Evaluation(float(p[2] - 0.006), None, truth), True, 40.0)


def test_the_place_judge_on_end_states():
    on = se3.make_T(se3.rot_z(0.4), [0.503, 0.104, 0.006])
    assert _end(on)[0] == "success"
    tilted = se3.make_T(se3.so3_exp(np.array([np.deg2rad(15), 0.0, 0.0])), [0.5, 0.1, 0.02])
    assert _end(tilted)[0] == "toppled"
    assert _end(se3.make_T(None, [0.512, 0.1, 0.006]))[0] == "misplaced"
    assert _end(se3.make_T(None, [0.5, 0.1, 0.030]))[0] == "misplaced"  # resting on something above the coaster
    assert _end(on, speed=0.02)[0] == "misplaced"
    assert np.isclose(np.degrees(upright_angle(tilted)), 15.0)


def test_place_refuses_peg_categories_and_pick(tmp_path):
    assert record_main(["--task", "place", "--category", "printed", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    assert record_main(["--task", "place", "--pick", "--out", str(tmp_path / "b"), "--quiet"]) == 2


@pytest.mark.slow
def test_a_kpam2_place_puts_the_mug_on_the_coaster_as_the_judge_says(tmp_path, record_first):
    path = record_first(tmp_path / "runs", "success", ["--task", "place", "--split", "train", "--time-limit", "20"])
    a = load_trial(path)
    info = a.info
    assert info.trial["task"] == "place" and info.outcome["reason"] == ""
    # The file's truth at the end: the mug on the coaster, upright, where the judge said.
    T_target = a.static("world", "p_target")
    p = np.array([a.truth_of(k)[-1] for k in ("mug_x", "mug_y", "mug_z")])
    q = np.array([a.truth_of(k)[-1] for k in ("mug_qx", "mug_qy", "mug_qz", "mug_qw")])
    assert np.hypot(*(p[:2] - T_target[:2, 3])) < 0.01 and abs(p[2] - T_target[2, 3]) < 0.002
    assert np.degrees(upright_angle(se3.T_from_pos_quat(p, q))) < 10.0
    # Held while the agent placed it, let go at the release, and the hand went up without it.
    phases = [name for _, name, _ in a.phases]
    assert phases[:2] == ["descend", "placed"] and phases[2:] == ["release", "retreat", "settle"]
    held = a.truth_of("held")
    assert held[0] == 1.0 and held[-1] == 0.0
    # The fingers as recorded: on the mug (its diameter apart) until the release, then open.
    assert a.info.trial["gripper"] and a.fingers is not None and a.fingers.shape == (len(a.t), 2)
    width = a.fingers.sum(axis=1)
    assert abs(width[0] - 2 * a.info.trial["instance"]["radius"]) < 0.003 and width[-1] > 0.079
    assert a.T_world_hand[-1, 2, 3] - a.T_world_hand[0, 2, 3] > 0.0
    # The contact the agent stopped on: the virtual sensor at p_bottom felt the coaster push up.
    assert a.wrench_keypoint[:, 2].max() > 2.0
    # Replay and export take it like any trial.
    from reports.replay import main as replay_main
    from rrd_helpers import rrd_chunks, static_entities, verify
    assert replay_main([str(path), "--out", str(tmp_path / "p.rrd"), "--quiet"]) == 0
    verify(tmp_path / "p.rrd")
    rows = rrd_chunks(tmp_path / "p.rrd")
    assert rows["/world/mug/body"] > 10 and rows["/world/p_target/coaster"] >= 1
    static = static_entities(tmp_path / "p.rrd")  # a static mug would shadow its moves: it would never leave the hand
    assert "/world/p_target/coaster" in static and not static & {"/world/mug/body", "/world/mug/handle"}
    # Before t = 0 the pick: the mug from the table into the fingers, as recorded on /pick/tf.
    assert a.pick is not None and a.pick.t[-1] < 0.0 and rows["/world/pick_object"] > 100
    assert rows["/world/pick_object/body"] == 1 and rows["/world/pick_object/handle"] == 1
    T_start = se3.T_inv(a.pick.T_world_hand[-1]) @ a.pick.T_world_object[-1]
    from reports.tasks.place import mug_poses
    T_tick0 = se3.T_inv(a.T_world_hand[0]) @ mug_poses(a)[0]
    assert np.allclose(T_start[:3, 3], T_tick0[:3, 3], atol=0.001)
    # The replay's fingers follow the recording: the left one's pose in the hand moves at the release.
    from reports.robot_model import frame_poses, load_panda
    poses = frame_poses(load_panda(), a.q[[0, -1]], ("panda_hand", "panda_leftfinger"), a.fingers[[0, -1]])
    y = [(se3.T_inv(poses["panda_hand"][i]) @ poses["panda_leftfinger"][i])[1, 3] for i in (0, 1)]
    assert np.allclose(y, a.fingers[[0, -1], 0])
    from kpam2_data.lerobot_export import main as export_main
    assert export_main([str(path.parent), "--out", str(tmp_path / "ds"), "--repo-id", "local/place", "--quiet"]) == 0
    assert read_trial_info(path).status == "success"
    # The dataset's last action dimension says when to let go: 0 while the agent acted, 1 from its done on.
    from policies.dataset import load_columns
    meta, columns, _ = load_columns(tmp_path / "ds", "local/place")
    assert meta.features["action"]["names"][-1] == "release"
    release, frame_t = columns["action"][:, -1], np.arange(len(columns["action"])) / 50.0
    t_done = next(t for t, name, _ in a.phases if name == "release")
    assert set(np.unique(release)) == {0.0, 1.0}
    assert np.all(release[frame_t < t_done - 1e-6] == 0.0) and np.all(release[frame_t >= t_done + 0.02] == 1.0)
    # A policy trained on it says it is done (the runner lets go) when its release output passes 0.5.
    import torch
    from policies.agents.lerobot_agent import LeRobotAgent, LeRobotAgentConfig
    from policies.imitation import main as train_main
    assert train_main([str(tmp_path / "ds"), "--steps", "2", "--batch-size", "8", "--out", str(tmp_path / "act"), "--quiet"]) == 0
    agent = LeRobotAgent(LeRobotAgentConfig(), tmp_path / "act" / "checkpoints" / "last" / "pretrained_model")
    agent.check_task("place")
    obs = KeypointObservation(0.0, {k: OrientedKeypoint.from_T(k, np.eye(4), "nominal") for k in ("p_bottom", "p_handle", "p_target")}, np.zeros(6))
    agent.reset(obs)
    for value, done in ((0.2, False), (0.9, True)):
        agent.post = lambda _, v=value: torch.tensor([[0.01, 0.0, -0.02, 0.0, 0.0, 0.0, v]])
        out = agent.act(obs)
        assert out.done is done and np.allclose(out.twist, [0.01, 0.0, -0.02, 0.0, 0.0, 0.0]) and out.wrench is None
