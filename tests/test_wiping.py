"""Whiteboard wiping end to end with real DART trials: the file, the judge against the logged geometry,
its failure reasons, determinism and bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.mcap_format import TASK_TOPICS, TOPICS, read_trial_info
from kpam2_data.tasks import task_spec
from kpam2_data.trial_arrays import load_trial
from kpam2_data.wiping import erase, ink_cells
from recorders.cli import main

WIPING = ["--task", "wiping", "--category", "erasers", "--quiet", "--no-table"]


def _record(out: Path, *extra: str) -> Path:
    assert main([*WIPING, "--out", str(out), "--trials", "1", *extra]) == 0
    (path,) = out.glob("*.mcap")
    return path


@pytest.fixture(scope="module")
def kpam2_wipe(tmp_path_factory, record_first) -> Path:
    return record_first(tmp_path_factory.mktemp("wipe"), "success", WIPING)


@pytest.mark.slow
def test_a_wiping_file_holds_the_wrench_action_and_the_judges_truth(kpam2_wipe):
    info = read_trial_info(kpam2_wipe)
    spec = task_spec("wiping")
    # every task topic but the depth camera's (pose_icp's), the servoed fingers' (place's), the pick's and the
    # corrective data's (--perturb, --shadow)
    others = {"/camera/points", "/gripper/joint_states", "/pick/joint_states", "/pick/tf", "/action/executed_twist",
              "/shadow/keypoint_twist", "/shadow/keypoint_wrench", "/shadow/phase"}
    assert set(info.message_counts) == set(TOPICS) | set(spec.extra_topics) == set(TOPICS) | (set(TASK_TOPICS) - others)
    assert info.outcome["erased_fraction"] > 0.9 and "wiped" in info.outcome["detail"]
    a = load_trial(kpam2_wipe)
    assert a.state_names == list(spec.state_names) and a.truth_names == list(spec.truth_names)
    assert a.wrench_cmd.shape == (len(a), 6)
    wiping = a.truth_of("wiping") > 0.5
    # The commanded force presses into the board (along -z of p_center), about the paper's 10 N.
    center = a.state[:, [a.state_names.index(f"p_center.r{r}{c}") for c in (0, 1) for r in range(3)]]
    z = np.array([se3.rot_from_6d(d)[:, 2] for d in center])
    pressed = -np.einsum("ij,ij->i", a.wrench_cmd[:, :3], z)[wiping]
    assert 7.0 < np.median(pressed) < 13.0


@pytest.mark.slow
def test_the_judge_agrees_with_the_logged_geometry_and_the_virtual_sensor(kpam2_wipe):
    """The truth the judge used is checked against what the log says independently: the edge offset
    against the hand's /tf, the true grasp and the true board pose; the normal force against the wrist
    sensor moved to p_center (the virtual sensor); the erased ink against the felt's logged poses."""
    a = load_trial(kpam2_wipe)
    T_edge_world = se3.T_inv(a.static("world", "p_board_edge"))
    front = np.einsum("ij,njk->nik", T_edge_world, a.tool_in_world("p_front"))[:, 1, 3]
    np.testing.assert_allclose(front, a.truth_of("front_edge_offset"), atol=1e-6)

    wiping = a.truth_of("wiping") > 0.5
    R_nominal_edge = (se3.T_inv(a.static("world", "nominal")) @ a.static("world", "p_board_edge"))[:3, :3]
    sensed = a.wrench_keypoint[:, :3] @ R_nominal_edge[:, 2]  # along the true board normal
    truth = a.truth_of("normal_force")
    assert abs(np.mean(sensed[wiping]) - np.mean(truth[wiping])) < 0.5
    assert 8.5 < np.mean(truth[wiping]) < 11.5 and np.std(truth[wiping]) < 1.5

    board = a.info.trial["board"]
    cells = ink_cells(board)
    erased = np.zeros(len(cells), dtype=bool)
    T_edge_center = np.einsum("ij,njk->nik", T_edge_world, a.tool_in_world("p_center"))
    for T, f in zip(T_edge_center, truth):
        erase(erased, cells, T, a.info.trial["instance"], f, board["erase_force"])
    assert erased.mean() == pytest.approx(a.info.outcome["erased_fraction"])


@pytest.mark.slow
def test_a_hovering_eraser_never_pressed_and_one_off_the_edge_is_off_edge(tmp_path):
    hover = _record(tmp_path / "hover", "--agent", "open_loop", "--agent-option", "soft_press=true", "--agent-option",
                    "press_depth=-0.015", "--seed", "2", "--time-limit", "12")
    out = read_trial_info(hover).outcome
    assert out["reason"] == "lost_contact" and "never pressed" in out["detail"], out
    assert load_trial(hover).truth_of("normal_force").max() < 0.5

    outside = _record(tmp_path / "outside", "--agent-option", "edge_inset=-0.025", "--seed", "2", "--time-limit", "12")
    out = read_trial_info(outside).outcome
    assert out["reason"] == "off_edge", out
    a = load_trial(outside)
    wiping = a.truth_of("wiping") > 0.5
    assert a.truth_of("front_edge_offset")[wiping][-1] < -0.02  # outside the board, past the tolerance


@pytest.mark.slow
def test_open_loop_wiping_runs_its_plan_on_the_perceived_surface_with_no_press(tmp_path):
    """The paper's baseline: p_front planned onto the perceived edge and surface, replayed on the joint servo.
    Where the detection puts the board too high the eraser never presses (seed 5's first draw)."""
    path = _record(tmp_path / "ol", "--agent", "open_loop", "--seed", "5", "--time-limit", "12")
    info = read_trial_info(path)
    assert info.trial["agent_config"]["soft_press"] is False
    assert info.outcome["reason"] == "lost_contact", info.outcome
    a = load_trial(path)
    wipe_start = next(t for t, phase, _ in a.phases if phase == "wipe")
    wiping = a.t >= wipe_start
    height = a.state[:, a.state_names.index("p_center.z")] - a.state[:, a.state_names.index("p_board_edge.z")]
    assert np.all(np.abs(height[wiping]) < 0.001)  # on the perceived surface: no press planned below it
    assert a.truth_of("normal_force")[wiping].max() < 5.0  # the true board lies lower: it never pressed
    assert a.wrench_cmd is not None and not np.any(a.wrench_cmd)  # no force commanded, none fed back


@pytest.mark.slow
def test_same_seed_same_wiping_log(tmp_path):
    a = _record(tmp_path / "a", "--seed", "5", "--time-limit", "2")
    b = _record(tmp_path / "b", "--seed", "5", "--time-limit", "2")
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize("args, message", [
    (["--category", "printed"], "unknown category 'printed' for task 'wiping' (known: erasers)"),
    (["--task-option", "board_x=[1.3,1.4]"], "cannot be reached by the arm"),
    (["--task-option", "board_x=0.5"], "--task-option board_x: expected a list of 2 numbers"),
    (["--task-option", "felt=1"], "task 'wiping' has no option(s) felt"),
])
def test_bad_wiping_input_is_one_line_and_exit_2(tmp_path, args, message):
    proc = subprocess.run([sys.executable, "-m", "recorders.cli", "--task", "wiping", *args, "--out", str(tmp_path / "o")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
