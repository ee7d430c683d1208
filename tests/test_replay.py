"""kpam2-replay: real trials (one success, one failure, one cut short) become Rerun recordings that the
rerun CLI verifies and that hold the expected entities; the robot drawn from Pinocchio FK of the
recorded joint positions stands where the recorded /tf puts the hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.trial_arrays import load_trial
from reports.replay import ENTITIES, display_frames, main, replay_trial
from reports.robot_model import frame_poses, load_panda
from rrd_helpers import rrd_chunks, verify



@pytest.fixture(scope="module")
def trials(tmp_path_factory, record_first) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("runs")
    # a kpam2 trial that inserts and an open-loop one that fails (jams, a safety stop), as the judge says
    return {"success": record_first(out, "success", ["--category", "printed", "--agent", "kpam2", "--split", "train",
                                                     "--time-limit", "40"]),
            "failed": record_first(out, "failed", ["--category", "printed", "--agent", "open_loop", "--time-limit", "10"])}


@pytest.mark.slow
def test_forward_kinematics_puts_the_hand_where_tf_does(trials):
    a = load_trial(trials["success"])
    assert a.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    hand = frame_poses(load_panda(), a.q, ("panda_hand",))["panda_hand"]
    # measured q carries 1e-5 rad of sensor noise; /tf is the true pose
    assert np.abs(hand[:, :3, 3] - a.T_world_hand[:, :3, 3]).max() < 1e-3
    angle = [np.linalg.norm(se3.so3_log(R.T @ S)) for R, S in zip(hand[:, :3, :3], a.T_world_hand[:, :3, :3])]
    assert max(angle) < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["success", "failed"])
def test_replay_verifies_and_holds_the_scene(trials, kind, tmp_path, capsys):
    out = tmp_path / "x.rrd"
    assert main([str(trials[kind]), "--out", str(out), "--quiet"]) == 0
    assert "frames at 30 fps" in capsys.readouterr().out
    verify(out)
    a = load_trial(trials[kind])
    assert a.info.status == kind
    rows = rrd_chunks(out)
    panda = load_panda()
    expected = {f"/{e}" for e in ENTITIES} | {f"/world/robot/{link}" for link in panda.links}
    assert expected <= set(rows), expected - set(rows)
    frames = len(display_frames(a.t, 30.0))
    assert frames == pytest.approx(a.t[-1] * 30, abs=2)
    for link in panda.links:  # one transform per displayed frame; geometry once, static
        assert rows[f"/world/robot/{link}"] == frames
        assert all(rows[p] == 1 for p in rows if p.startswith(f"/world/robot/{link}/collision/"))
    assert rows["/world/keypoint_force"] == frames
    assert rows["/plots/force"] == len(a) + 1  # every sample, plus the static series names
    assert rows["/phase"] == len(a.phases) + 1  # each change, plus the outcome


@pytest.mark.slow
def test_truncated_trial_replays_up_to_its_last_whole_chunk(trials, tmp_path):
    data = trials["success"].read_bytes()
    cut = tmp_path / (trials["success"].name + ".part")
    cut.write_bytes(data[: len(data) // 2])
    whole, part = load_trial(trials["success"]), load_trial(cut)
    r = replay_trial(cut, progress=False)
    assert r.output == tmp_path / trials["success"].name.replace(".mcap", ".rrd")
    verify(r.output)
    assert 0 < r.samples == len(part) < len(whole)
    assert r.frames == len(display_frames(part.t, 30.0))
    rows = rrd_chunks(r.output)
    assert rows["/plots/insertion_depth"] == len(part) + 1
    assert rows["/phase"] == sum(t <= part.t[-1] for t, _, _ in part.phases)  # no outcome


def test_display_frames_are_at_the_display_rate():
    t = np.arange(0, 1234) * 0.01
    idx = display_frames(t, 30.0)
    assert idx[0] == 0 and idx[-1] == len(t) - 1 and np.all(np.diff(idx) > 0)
    assert np.all(np.abs(np.diff(t[idx][:-1]) - 1 / 30) <= 0.01 + 1e-9)
    assert len(display_frames(t[:1], 30.0)) == 1


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "junk.mcap").write_bytes(b"not mcap")
    assert main([str(tmp_path / "missing.mcap")]) == 2
    assert main([str(tmp_path / "junk.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no such file" in err[0] and "not an MCAP" in err[1]
    with pytest.raises(SystemExit) as exit_:
        main([str(tmp_path / "junk.mcap"), "--fps", "0"])
    assert exit_.value.code == 2


@pytest.mark.slow
def test_unwritable_output_is_one_line_and_exit_2(trials, tmp_path, capsys):
    assert main([str(trials["failed"]), "--out", str(tmp_path / "no" / "x.rrd"), "--quiet"]) == 2
    assert main([str(trials["failed"]), "--out", str(tmp_path), "--quiet"]) == 2  # a folder
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "does not exist" in err[0] and "cannot write" in err[1]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["success", "failed"])
def test_wiping_replay_draws_its_scene_and_erases_the_ink_as_the_judge(wiping_trials, kind, tmp_path):
    from reports.replay import entities
    from reports.tasks.wiping import INK_PATH, erase_ticks

    out = tmp_path / "w.rrd"
    assert main([str(wiping_trials[kind]), "--out", str(out), "--quiet"]) == 0
    verify(out)
    a = load_trial(wiping_trials[kind])
    rows = rrd_chunks(out)
    assert {f"/{e}" for e in entities("wiping")} <= set(rows) and "/world/p_hole_top/fixture" not in rows
    first = erase_ticks(a)  # re-erased tick by tick from the true pose and force: the judge's ink at every tick
    assert np.array_equal([(first <= i).mean() for i in range(len(a))], a.truth_of("erased_fraction"))
    assert kind == "failed" or (first < len(a)).any()
    frames = display_frames(a.t, 30.0)
    assert rows[f"/{INK_PATH}"] == len({tuple(first <= i) for i in frames})  # logged at each change only
    assert rows["/world/robot/panda_hand"] == rows["/world/keypoint_force"] == len(frames)
    assert rows["/plots/normal_force"] == rows["/plots/erased_fraction"] == len(a) + 1
