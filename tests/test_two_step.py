"""Two-step perception as the paper's (``recorders.look``): a real DART trial whose arm carries the wrist camera
over the first detection of the hole, looks again from there, then goes to the start pose; the error model is
one function of the camera's distance."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.mcap_format import read_trial_info
from kpam2_data.robot import T_HAND_WRIST_CAMERA
from recorders.cli import main as record_main
from recorders.look import look_pose
from sim_dart.perception import PerceptionConfig, detect


def test_the_detection_error_is_proportional_to_the_distance():
    p = PerceptionConfig()
    assert p.error_at(p.view_distance) == p.error == 0.005  # the start view's, to the bit
    assert p.error_at(0.32) == pytest.approx(0.002) and p.error_at(1.6) == pytest.approx(0.010)
    assert PerceptionConfig(two_step=True).effective_error == pytest.approx(0.002)
    true = OrientedKeypoint("p_hole_top", np.zeros(3), np.eye(3))
    for distance in (0.2, 0.32, 0.8):
        seen = detect(true, p, np.random.default_rng(0), distance)
        assert np.linalg.norm(seen.position) == pytest.approx(p.error_at(distance), rel=1e-12)
    with pytest.raises(ValueError, match="look_distance must be positive"):
        PerceptionConfig(look_distance=0.0)


def test_look_pose_puts_the_camera_above_the_target():
    rng = np.random.default_rng(1)
    T_world_start = se3.make_T(se3.random_rotation_of_angle(rng, 0.3), [0.5, 0.1, 0.2])
    T_hand_kp = se3.make_T(se3.random_rotation_of_angle(rng, 0.2), [0.0, 0.01, 0.2])
    target = np.array([0.52, 0.08, 0.01])
    T = look_pose(T_world_start, T_hand_kp, target, 0.32)
    camera = T @ se3.T_inv(T_hand_kp) @ np.array(T_HAND_WRIST_CAMERA)
    assert np.allclose(camera[:3, 3], target + [0, 0, 0.32], atol=1e-12)
    assert np.allclose(T[:3, :3], T_world_start[:3, :3])  # turned as it was: the move is a translation


@pytest.mark.slow
def test_a_two_step_trial_moves_looks_again_and_records_it(tmp_path):
    out = tmp_path / "two"
    assert record_main(["--task", "peg_hole", "--category", "usb", "--two-step", "--trials", "1", "--seed", "5",
                        "--time-limit", "1", "--quiet", "--no-table", "--out", str(out)]) == 0
    (path,) = out.glob("peg_hole_usb_two-step_kpam2_s5_0000.mcap")
    info = read_trial_info(path)
    look, perception = info.trial["look"], info.trial["config"]["perception"]
    assert perception["two_step"] and perception["look_distance"] == 0.32
    # The camera got there, and the error is the model's at the distance it had.
    assert look["distance_m"] == pytest.approx(0.32, abs=0.006)  # above the first detection (5 mm off)
    assert look["error_m"] == pytest.approx(0.005 * look["distance_m"] / 0.8, rel=1e-9)
    assert look["first_error_m"] == pytest.approx(0.005, rel=1e-9)
    assert info.trial["hole_detection_error_m"] == pytest.approx(look["error_m"], rel=1e-9)
    assert se3.pose_from_dict(look["first_pose"])[:3, 3] != pytest.approx(se3.pose_from_dict(info.trial["hole_pose_perceived"])[:3, 3])
    # The motion is in the file before t = 0: the arm's joints and the hand, from home to the start pose.
    with open(path, "rb") as f:
        pick = [(m.log_time, c.topic) for _, c, m in make_reader(f).iter_messages(topics=["/pick/joint_states"])]
    origin = info.trial["log_time_origin_ns"]
    assert len(pick) > 100 and pick[0][0] - origin < -look["duration_s"] * 1e9
    assert look["duration_s"] > 1.0
