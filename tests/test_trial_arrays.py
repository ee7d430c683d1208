"""load_trial: a real recorded trial decoded into arrays agrees with its own metadata and counts."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from kpam2_data.mcap_format import TrialFileError, read_trial_info
from kpam2_data.state import STATE_NAMES
from kpam2_data.trial_arrays import load_trial
from recorders.cli import main


@pytest.fixture(scope="module")
def trial_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    assert main(["--category", "lego", "--trials", "1", "--seed", "5", "--time-limit", "5", "--quiet",
                 "--no-table", "--out", str(out)]) == 0
    return next(out.glob("*.mcap"))


@pytest.mark.slow
def test_arrays_match_the_file(trial_file):
    info = read_trial_info(trial_file)
    a = load_trial(trial_file)
    assert len(a) == info.message_counts["/joint_states"] == info.message_counts["/agent/state"]
    assert a.state_names == list(STATE_NAMES) and a.state.shape == (len(a), len(STATE_NAMES))
    assert np.all(np.diff(a.t) > 0) and a.q.shape == (len(a), 7)
    assert len(a.phases) == info.message_counts["/agent/phase"] and a.phases[0][1] == "approach"
    # the recorder's insertion depth at the last tick is the outcome's; the arrays recompute it from /tf
    assert a.insertion_depth()[-1] == pytest.approx(info.outcome["insertion_depth"], abs=1e-9)
    # what the agent saw: the state's wrench columns are the /keypoint_wrench messages
    assert np.allclose(a.state[:, -6:], a.wrench_keypoint)


@pytest.mark.slow
def test_truncated_file_gives_its_closed_chunks(trial_file, tmp_path):
    whole = load_trial(trial_file)
    cut = tmp_path / "cut.mcap.part"
    data = trial_file.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    part = load_trial(cut)
    assert part.info.status == "incomplete" and 0 < len(part) < len(whole)
    assert np.array_equal(part.q, whole.q[: len(part)])


def test_garbage_is_a_trial_file_error(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(TrialFileError, match="not an MCAP file"):
        load_trial(bad)
    shutil.rmtree(tmp_path)


@pytest.mark.slow
def test_bulk_decoded_vectors_are_the_full_decodings(trial_file, tmp_path):
    """load_vectors reads a twist, a wrench and the state off the payloads' tails: the same values and
    clock as the full (rosbags) decoding."""
    from kpam2_data.trial_arrays import load_vectors

    a = load_trial(trial_file)
    topics = ("/agent/state", "/action/keypoint_twist", "/keypoint_wrench")
    info, t, values, names = load_vectors(trial_file, topics)
    assert names == a.state_names and np.array_equal(t, a.t) and info.outcome == a.info.outcome
    for topic, full in zip(topics, (a.state, a.twist, a.wrench_keypoint)):
        assert np.array_equal(values[topic], full), topic


def test_wrench_frame_metrics_read_the_moment_arms_and_eq1_against_the_virtual_sensor():
    """Fig. 6's measures on a known contact: 5-8 N through a point 150 mm and 30 mm off the wrist F/T's axis and
    2 mm off the keypoint; the raw wrist biased and eq. (1) in world axes, both tared over the first 0.2 s."""
    from types import SimpleNamespace

    from kpam2_data import se3
    from kpam2_data.trial_metrics import wrench_frame_metrics

    t = np.arange(100) * 0.01
    f = np.zeros((100, 3))
    f[30:, 2] = -np.linspace(5.0, 8.0, 70)  # pressing from 0.3 s on
    def wrench(r):
        return np.hstack([f, np.cross(r, f)])
    kp = wrench(np.array([0.002, 0.0, 0.0]))
    wrist = wrench(np.array([0.03, 0.0, -0.15])) + [0.4, -0.2, 1.5, 0.01, 0.02, -0.03]  # bias and tool weight
    R_world_nominal = se3.rot_z(0.7)
    estimate = np.hstack([kp[:, :3] @ R_world_nominal.T, kp[:, 3:] @ R_world_nominal.T]) + [0.1, 0.2, 0.3, 0.0, 0.0, 0.0]
    arrays = SimpleNamespace(t=t, wrench_keypoint=kp, wrench_wrist=wrist, wrench_estimate=estimate,
                             static_frames={("world", "nominal"): se3.make_T(R_world_nominal, [0.5, 0.0, 0.1])})
    m = wrench_frame_metrics(arrays)
    assert m["press_ticks"] == 70 and m["press_force_n"] == pytest.approx(6.5, abs=0.05)
    assert m["wrist_lever_m"] == pytest.approx(0.03, abs=1e-9)  # the force along the axis: its offset alone
    assert m["keypoint_lever_m"] == pytest.approx(0.002, abs=1e-9)
    assert m["estimate_force_error_n"] == pytest.approx(0.0, abs=1e-9)
    arrays.wrench_estimate = np.zeros((0, 6))  # an import without eq. (1): nothing measured
    assert wrench_frame_metrics(arrays) == {}
