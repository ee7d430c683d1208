"""Imitation end to end with real parts: real trials -> kpam2-export (LeRobot's dataset API) ->
LeRobotDataset -> LeRobot training (ours and stock lerobot-train) -> the learned agent in a closed-loop
DART trial."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kpam2_data.lerobot_env import offline_quiet_lerobot
from kpam2_data.lerobot_export import main as export_main, read_provenance
from kpam2_data.mcap_format import read_trial_info
from kpam2_data.state import ACTION_NAMES, POSE_NAMES, WRENCH_NAMES
from recorders.cli import main as record_main

offline_quiet_lerobot()
FPS = 50
REPO = "local/kpam2_test"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs(tmp_path_factory, printed_successes):
    """Three successful kpam2 trials, one failed open-loop trial and one killed (incomplete) trial."""
    out = tmp_path_factory.mktemp("runs")
    for path in printed_successes:
        shutil.copy(path, out / path.name)
    assert record_main(["--category", "printed", "--agent", "open_loop", "--trials", "1", "--seed", "7",
                        "--time-limit", "1.0", "--quiet", "--no-table", "--out", str(out)]) == 0
    whole = sorted(out.glob("*kpam2*.mcap"))[0].read_bytes()
    (out / "peg_hole_printed_train_kpam2_s9_0000.mcap.part").write_bytes(whole[: len(whole) // 2])
    return out


@pytest.fixture(scope="module")
def dataset(runs, tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "kpam2_test"
    assert export_main([str(runs), "--out", str(root), "--repo-id", REPO, "--fps", str(FPS), "--quiet"]) == 0
    return root


def _successes(runs: Path) -> list[Path]:
    return [f for f in sorted(runs.glob("*.mcap")) if read_trial_info(f).status == "success"]


def test_export_loads_as_a_plain_lerobot_dataset(runs, dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(REPO, root=dataset)
    ok = _successes(runs)
    assert len(ok) == 3  # the failed open-loop trial and the killed one are not there
    # frames from the message counts: ticks at 100 Hz from t = 0, one frame per 1/FPS
    expected = [int(np.floor((read_trial_info(f).message_counts["/agent/state"] - 1) * FPS / 100 + 1e-6)) + 1 for f in ok]
    assert ds.num_episodes == len(ok) and ds.num_frames == sum(expected) and ds.fps == FPS
    assert ds.meta.features["observation.state"]["names"] == list(POSE_NAMES)
    assert ds.meta.features["observation.environment_state"]["names"] == list(WRENCH_NAMES)
    assert ds.meta.features["action"]["names"] == list(ACTION_NAMES)
    table = ds.hf_dataset.with_format("numpy")
    ep, ts, fi = (np.asarray(table[k]) for k in ("episode_index", "timestamp", "frame_index"))
    for e, n in enumerate(expected):
        sel = ep == e
        assert sel.sum() == n
        assert np.all(np.diff(ts[sel]) > 0) and np.allclose(ts[sel], fi[sel] / FPS, atol=1e-6)
    assert ds[0]["task"] == "peg_hole: insert the printed peg into its hole"
    prov = read_provenance(dataset)
    assert sorted(prov.source_file) == sorted(str(f.resolve()) for f in ok)
    assert set(prov.instance_split) == {"train"} and list(prov.n_frames) == expected


def test_the_same_export_gives_the_same_bytes_whatever_the_string_hashing(runs, dataset, tmp_path):
    """Another process (another PYTHONHASHSEED) exporting the same trials writes every file of the dataset
    byte for byte the same: LeRobot's stats.json listed its features in the order of a set of names."""
    again = tmp_path / "again"
    env = {**os.environ, "PYTHONHASHSEED": "12345", "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
    done = subprocess.run([str(Path(sys.executable).parent / "kpam2-export"), str(runs), "--out", str(again),
                           "--repo-id", REPO, "--fps", str(FPS), "--quiet"], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    files = sorted(p.relative_to(dataset) for p in dataset.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for f in files:
        assert (dataset / f).read_bytes() == (again / f).read_bytes(), f


def test_export_state_is_what_the_agent_saw(runs, dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from kpam2_data.trial_arrays import load_trial

    ds = LeRobotDataset(REPO, root=dataset)
    prov = read_provenance(dataset)
    a = load_trial(prov.source_file[0])
    k = 10  # frame 10 at 0.2 s = agent tick 20
    item = ds[k]
    assert np.allclose(item["observation.state"].numpy(), a.state[2 * k, :18], atol=1e-6)
    assert np.allclose(item["observation.environment_state"].numpy(), a.state[2 * k, 18:], atol=1e-5)
    assert np.allclose(item["action"].numpy(), a.twist[2 * k], atol=1e-6)


def test_the_export_skips_image_embedding_only_where_nothing_is_embedded(dataset, tmp_path):
    import datasets
    from lerobot.datasets import dataset_writer
    from PIL import Image

    embed = dataset_writer.embed_images  # the export's wrapper, installed by the dataset fixture's export
    assert embed.kpam2_skips_plain
    plain = datasets.Dataset.from_dict({"x": [[1.0, 2.0]] * 3})
    assert embed(plain) is plain
    path = tmp_path / "a.png"
    Image.new("RGB", (2, 2), (255, 0, 0)).save(path)
    images = datasets.Dataset.from_dict({"im": [str(path)]}, features=datasets.Features({"im": datasets.Image()}))
    embedded = embed(images).with_format("arrow")[:]
    assert embedded.column("im")[0]["bytes"].as_py() == path.read_bytes()  # embedded as LeRobot does


def test_export_refusals_are_one_line(runs, tmp_path, capsys):
    assert export_main([str(runs), "--out", str(tmp_path / "a"), "--repo-id", REPO, "--fps", "200", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot resample at 200 fps: recorded at 100 Hz" in err and "\n" not in err
    assert not (tmp_path / "a").exists()
    assert export_main([str(runs), "--out", str(tmp_path / "b"), "--repo-id", REPO, "--agent", "open_loop"]) == 2
    assert "no successful trial to export" in capsys.readouterr().err
    assert export_main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "c"), "--repo-id", REPO]) == 2


def test_window_sampler_matches_lerobot_delta_timestamps(dataset):
    """Our in-memory windows equal what LeRobotDataset returns with delta_timestamps, padding included."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from policies.dataset import load_columns
    from policies.windows import WindowSampler

    obs_d, act_d = [-1, 0], list(range(-1, 15))
    ds = LeRobotDataset(REPO, root=dataset, delta_timestamps={
        "observation.state": [d / FPS for d in obs_d], "observation.environment_state": [d / FPS for d in obs_d],
        "action": [d / FPS for d in act_d]})
    _, columns, episode_index = load_columns(dataset, REPO)
    sampler = WindowSampler(columns, episode_index, {"observation.state": obs_d,
                                                     "observation.environment_state": obs_d, "action": act_d}, 0)
    ends = np.flatnonzero(np.diff(episode_index))
    for i in [0, 1, int(ends[0]), int(ends[0]) + 1, len(episode_index) - 3, len(episode_index) - 1]:
        sampler.rng = type("fixed", (), {"integers": staticmethod(lambda lo, hi, n, i=i: np.full(n, i))})()
        ours = sampler.batch(1)
        theirs = ds[i]
        for key in ("observation.state", "action", "action_is_pad", "observation.state_is_pad"):
            assert np.array_equal(ours[key][0], theirs[key].numpy()), (i, key)


def test_train_act_then_drive_a_closed_loop_trial(dataset, tmp_path):
    from lerobot.policies.act.modeling_act import ACTPolicy
    from policies.imitation import main as train_main

    run = tmp_path / "train"
    assert train_main([str(dataset), "--policy", "act", "--steps", "20", "--batch-size", "16", "--out", str(run),
                       "--quiet"]) == 0
    model = run / "checkpoints" / "last" / "pretrained_model"
    assert ACTPolicy.from_pretrained(model).config.chunk_size == 10
    assert json.loads((model / "kpam2_agent.json").read_text())["fps"] == FPS
    out = tmp_path / "eval"
    assert record_main(["--category", "printed", "--split", "heldout", "--agent", f"lerobot:{model}", "--trials", "1",
                        "--time-limit", "1.0", "--quiet", "--no-table", "--out", str(out)]) == 0
    info = read_trial_info(next(out.glob("*.mcap")))
    assert info.status in ("success", "failed") and info.trial["agent_config"]["policy_type"] == "act"
    assert info.trial["instance"]["split"] == "heldout"
    assert 45 <= info.message_counts["/action/keypoint_twist"] <= 52  # 1 s at the dataset's 50 fps


def test_train_diffusion_and_act_through_the_agent_interface(dataset, tmp_path):
    from kpam2_data.keypoints import OrientedKeypoint
    from kpam2_data.state import KeypointObservation
    from policies.agents import make_agent
    from policies.imitation import main as train_main

    run = tmp_path / "diff"
    assert train_main([str(dataset), "--policy", "diffusion", "--steps", "3", "--batch-size", "8", "--out", str(run),
                       "--quiet"]) == 0
    agent = make_agent(f"lerobot:{run / 'checkpoints' / 'last' / 'pretrained_model'}")
    obs = KeypointObservation(0.0, {n: OrientedKeypoint.from_T(n, np.eye(4)) for n in ("p_peg_end", "p_hole_top")},
                              np.zeros(6))
    agent.reset(obs)
    twists = [agent.act(obs).twist for _ in range(10)]  # crosses one 8-action chunk
    assert all(t.shape == (6,) and np.all(np.isfinite(t)) for t in twists) and agent.rate_hz == FPS
    assert all(np.linalg.norm(t[:3]) <= 0.05 + 1e-9 for t in twists)


def test_train_under_accelerate_launch_in_two_cpu_processes(dataset, tmp_path):
    """kpam2-train unchanged under ``accelerate launch`` with 2 processes on the CPU (accelerate's torchrun
    launcher; ``--cpu`` alone starts one process unless MPI is there): one checkpoint in LeRobot's layout,
    written by the main process, that the ``lerobot:PATH`` agent loads."""
    import socket

    from kpam2_data.keypoints import OrientedKeypoint
    from kpam2_data.state import KeypointObservation
    from policies.agents import make_agent

    with socket.socket() as s:  # not the default 29500: another launch may hold it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bin_dir, run = Path(sys.executable).parent, tmp_path / "ddp"
    cmd = [str(bin_dir / "accelerate"), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
           "--mixed_precision", "no", "--dynamo_backend", "no", "--main_process_port", str(port),
           str(bin_dir / "kpam2-train"), str(dataset), "--steps", "3", "--batch-size", "8", "--device", "cpu",
           "--out", str(run), "--quiet"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "on cpu in 2 processes" in done.stdout and done.stdout.count("kpam2-train:") == 1, done.stdout
    checkpoints = run / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir()) == ["000003", "last"]
    assert (checkpoints / "last").resolve() == (checkpoints / "000003").resolve()
    state = json.loads((checkpoints / "000003" / "training_state" / "training_step.json").read_text())
    assert state["step"] == 3 and state["num_processes"] == 2
    model = checkpoints / "last" / "pretrained_model"
    assert json.loads((model / "kpam2_agent.json").read_text())["fps"] == FPS
    agent = make_agent(f"lerobot:{model}")
    obs = KeypointObservation(0.0, {n: OrientedKeypoint.from_T(n, np.eye(4)) for n in ("p_peg_end", "p_hole_top")},
                              np.zeros(6))
    agent.reset(obs)
    twist = agent.act(obs).twist
    assert twist.shape == (6,) and np.all(np.isfinite(twist)) and agent.rate_hz == FPS


def test_bad_training_input_is_one_line(dataset, tmp_path, capsys):
    from policies.imitation import main as train_main

    assert train_main([str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "not a LeRobot dataset" in capsys.readouterr().err
    assert train_main([str(tmp_path), "--out", str(tmp_path / "r"), "--threads", "0"]) == 2
    assert capsys.readouterr().err.strip() == "kpam2-train: error: --threads must be at least 1"
    assert train_main([str(dataset), "--out", str(tmp_path / "r"), "--keyframe-weight", "nan"]) == 2
    assert capsys.readouterr().err.strip() == "kpam2-train: error: --keyframe-weight must be a positive number"
    assert not (tmp_path / "r").exists()
    assert record_main(["--agent", f"lerobot:{tmp_path}", "--out", str(tmp_path / "e"), "--quiet"]) == 2
    assert "not a LeRobot pretrained_model folder" in capsys.readouterr().err


def test_a_resumed_run_trains_on_what_an_uninterrupted_one_would(runs, dataset, tmp_path, capsys):
    """--resume: 3 steps, then on to 6, gives the weights and optimizer state of 6 steps in one run, bit
    for bit (LeRobot's checkpoint reader, the checkpoint's processors, the same batches); the settings are
    the run's, and what cannot be resumed is one line."""
    from policies.imitation import main as train_main

    flags = ["--batch-size", "8", "--keyframe-weight", "3", "--seed", "2", "--threads", "1", "--quiet"]
    assert train_main([str(dataset), "--steps", "6", "--out", str(tmp_path / "one"), *flags]) == 0
    assert train_main([str(dataset), "--steps", "3", "--out", str(tmp_path / "two"), *flags]) == 0
    assert train_main([str(dataset), "--steps", "6", "--resume", str(tmp_path / "two"), "--quiet"]) == 0
    assert "trained 6 steps (resumed at step 3)" in capsys.readouterr().out
    one, two = (tmp_path / run / "checkpoints" for run in ("one", "two"))
    assert sorted(p.name for p in two.iterdir()) == ["000003", "000006", "last"]
    assert (two / "last").resolve() == (two / "000006").resolve()
    for part in ("pretrained_model/model.safetensors", "training_state/optimizer_state.safetensors",
                 "pretrained_model/policy_preprocessor_step_3_normalizer_processor.safetensors"):
        assert (one / "000006" / part).read_bytes() == (two / "000006" / part).read_bytes(), part
    note = json.loads((two / "last" / "pretrained_model" / "kpam2_agent.json").read_text())
    assert note["resumed_at"] == [3] and note["keyframe_weight"] == 3.0 and note["steps"] == 6
    # every checkpoint carries the note, so a run killed between checkpoints resumes from its newest
    assert json.loads((two / "000003" / "pretrained_model" / "kpam2_agent.json").read_text())["steps"] == 3

    bad = [(["--resume", str(tmp_path / "two"), "--steps", "6"], f"{tmp_path / 'two'} is already at step 6"),
           (["--resume", str(tmp_path / "two"), "--steps", "9", "--seed", "1", "--option", "chunk_size=5"],
            "--resume carries on the run with its own settings: drop --seed, --option"),
           (["--resume", str(tmp_path), "--steps", "9"], "not a kpam2-train run"),
           (["--steps", "9"], "--out is required (or --resume RUN)")]
    for args, message in bad:
        assert train_main([str(dataset), *args, "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("kpam2-train: error: ") and message in err and "\n" not in err, err
    # another dataset may carry the run on only with the features it was trained on
    other = tmp_path / "elapsed"
    assert export_main([str(runs), "--out", str(other), "--repo-id", "local/elapsed", "--fps", str(FPS), "--elapsed",
                        "--quiet"]) == 0
    assert train_main([str(other), "--resume", str(tmp_path / "two"), "--steps", "9", "--quiet"]) == 2
    assert "not the features the resumed run was trained on" in capsys.readouterr().err
    broken = tmp_path / "broken"  # a damaged checkpoint: its optimizer state cut short
    shutil.copytree(two, broken / "checkpoints", symlinks=True)
    state = broken / "checkpoints" / "000006" / "training_state" / "optimizer_state.safetensors"
    state.write_bytes(state.read_bytes()[:100])
    assert train_main([str(dataset), "--resume", str(broken), "--steps", "9", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("kpam2-train: error: --resume: cannot load ") and "\n" not in err, err
    assert sorted(p.name for p in two.iterdir()) == ["000003", "000006", "last"]


def test_decay_steps_lower_the_rate_along_a_half_cosine_and_a_resumed_run_may_add_them(dataset, tmp_path, capsys):
    """--decay-steps D: constant, then a half cosine to 0 over the last D steps; 3 constant steps resumed to 6
    with the decay are the 6 steps of one run with it, bit for bit."""
    from policies.imitation import lr_factor, main as train_main

    assert [lr_factor(k, 6, 3) for k in (1, 2, 3, 4)] == [1.0, 1.0, 1.0, 1.0]
    assert np.isclose(lr_factor(5, 6, 3), 0.75) and np.isclose(lr_factor(6, 6, 3), 0.25)
    flags = ["--batch-size", "8", "--seed", "3", "--threads", "1", "--quiet"]
    assert train_main([str(dataset), "--steps", "6", "--decay-steps", "3", "--out", str(tmp_path / "one"), *flags]) == 0
    assert train_main([str(dataset), "--steps", "3", "--out", str(tmp_path / "two"), *flags]) == 0
    assert train_main([str(dataset), "--steps", "6", "--decay-steps", "3", "--resume", str(tmp_path / "two"), "--quiet"]) == 0
    one, two = (tmp_path / run / "checkpoints" / "000006" for run in ("one", "two"))
    for part in ("pretrained_model/model.safetensors", "training_state/optimizer_state.safetensors"):
        assert (one / part).read_bytes() == (two / part).read_bytes(), part
    groups = json.loads((two / "training_state" / "optimizer_param_groups.json").read_text())
    assert np.isclose(groups[0]["lr"], 1e-4 * 0.25)  # ACT's preset 1e-4, at the decay's last step
    assert json.loads((two / "pretrained_model" / "kpam2_agent.json").read_text())["decay_steps"] == 3
    # carried on again without a decay: the preset's rate, not the decayed one the checkpoint holds
    assert train_main([str(dataset), "--steps", "7", "--resume", str(tmp_path / "two"), "--quiet"]) == 0
    groups = json.loads((tmp_path / "two" / "checkpoints" / "000007" / "training_state" / "optimizer_param_groups.json").read_text())
    assert groups[0]["lr"] == 1e-4
    capsys.readouterr()
    bad = [(["--steps", "6", "--decay-steps", "7", "--out", str(tmp_path / "x")], "--decay-steps 7: must be between 0 and --steps (6)"),
           (["--steps", "6", "--decay-steps", "3", "--policy", "diffusion", "--out", str(tmp_path / "y")],
            "--decay-steps: diffusion trains with LeRobot's own schedule")]
    for args, message in bad:
        assert train_main([str(dataset), *args, "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err, err


def test_stock_lerobot_train_runs_on_the_export(dataset, tmp_path, stock_lerobot_train):
    stock_lerobot_train(REPO, dataset, tmp_path / "stock")
    shutil.rmtree(tmp_path / "stock")


def test_wiping_exports_its_spec_and_a_dataset_holds_one_task(runs, wiping_trials, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from kpam2_data.tasks import task_spec
    from kpam2_data.trial_arrays import load_trial

    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for f in [wiping_trials["success"], *_successes(runs)[:1]]:
        shutil.copy(f, mixed)
    assert export_main([str(mixed), "--out", str(tmp_path / "m"), "--repo-id", "local/m", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "a dataset holds one task" in err and "1 peg_hole, 1 wiping" in err and "\n" not in err
    root = tmp_path / "wiping"
    assert export_main([str(mixed), "--task", "wiping", "--out", str(root), "--repo-id", "local/w", "--quiet"]) == 0
    spec = task_spec("wiping")
    ds = LeRobotDataset("local/w", root=root)
    assert ds.num_episodes == 1 and ds[0]["task"] == spec.instruction.format(category="erasers")
    assert ds.meta.features["observation.state"]["names"] == list(spec.pose_names)
    assert ds.meta.features["action"]["names"] == list(spec.action_names) and len(spec.action_names) == 12
    a = load_trial(wiping_trials["success"])
    item = ds[10]  # frame 10 at 0.2 s = agent tick 20
    assert np.allclose(item["observation.state"].numpy(), a.state[20, :len(spec.pose_names)], atol=1e-6)
    assert np.allclose(item["action"].numpy(), np.concatenate([a.twist[20], a.wrench_cmd[20]]), atol=1e-5)


def test_a_policy_learned_from_wiping_drives_a_wiping_trial_with_wrench_actions(wiping_trials, dataset, tmp_path):
    """Export a successful wiping trial, train ACT on it briefly, and let it drive a wiping trial: the
    learned action is the twist and the wrench, which the torque interface applies. A peg-hole policy is
    refused for wiping in one line."""
    from policies.imitation import main as train_main

    root = tmp_path / "wiping_ds"
    assert export_main([str(wiping_trials["success"]), "--out", str(root), "--repo-id", "local/w", "--fps", str(FPS),
                        "--quiet"]) == 0
    run = tmp_path / "train"
    assert train_main([str(root), "--policy", "act", "--steps", "20", "--batch-size", "16", "--out", str(run), "--quiet"]) == 0
    model = run / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "eval"
    assert record_main(["--task", "wiping", "--category", "erasers", "--agent", f"lerobot:{model}", "--trials", "1",
                        "--time-limit", "1.0", "--quiet", "--no-table", "--out", str(out)]) == 0
    from kpam2_data.trial_arrays import load_trial

    a = load_trial(next(out.glob("*.mcap")))
    assert a.info.trial["agent_config"]["policy_type"] == "act" and 45 <= len(a) <= 52
    assert np.abs(a.wrench_cmd[:, :3]).max() > 0.1  # the policy's own wrench, not the pure impedance's zero

    peg_run = tmp_path / "peg"
    assert train_main([str(dataset), "--policy", "act", "--steps", "2", "--batch-size", "8", "--out", str(peg_run), "--quiet"]) == 0
    peg_model = peg_run / "checkpoints" / "last" / "pretrained_model"
    proc = subprocess.run([sys.executable, "-m", "recorders.cli", "--task", "wiping", "--agent", f"lerobot:{peg_model}",
                           "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert proc.returncode == 2 and "trained on another task's layout" in proc.stderr and "Traceback" not in proc.stderr


def test_an_ensemble_drives_with_the_mean_of_its_members(dataset, tmp_path, capsys):
    """Two ACT checkpoints of the same dataset (other seeds; the second's frames drawn by keyframe weights) as
    ``ensemble:A,B``: its twist is the mean of the two agents' on the same observations, it drives a trial under a
    short file name, and one checkpoint is refused."""
    from kpam2_data.keypoints import OrientedKeypoint
    from kpam2_data.state import KeypointObservation
    from policies.agents import make_agent
    from policies.imitation import main as train_main

    models = []
    for seed in (0, 1):
        run = tmp_path / f"m{seed}"
        assert train_main([str(dataset), "--steps", "10", "--batch-size", "8", "--seed", str(seed), "--out", str(run),
                           "--quiet", "--keyframe-weight", str(1 + 4 * seed)]) == 0
        models.append(run / "checkpoints" / "last" / "pretrained_model")
    assert json.loads((models[1] / "kpam2_agent.json").read_text())["keyframe_weight"] == 5
    spec = "ensemble:" + ",".join(map(str, models))
    agents = [make_agent(spec), *(make_agent(f"lerobot:{m}") for m in models)]
    rng = np.random.default_rng(0)
    for k in range(5):
        T = np.eye(4)
        T[:3, 3] = rng.normal(0, 0.01, 3)
        obs = KeypointObservation(k / FPS, {n: OrientedKeypoint.from_T(n, T) for n in ("p_peg_end", "p_hole_top")},
                                  rng.normal(0, 2, 6))
        if k == 0:
            for a in agents:
                a.reset(obs)
        both, one, two = (a.act(obs).twist for a in agents)
        assert np.allclose(both, (one + two) / 2) and not np.allclose(one, two)
    out = tmp_path / "eval"
    assert record_main(["--agent", spec, "--trials", "1", "--time-limit", "0.3", "--quiet", "--no-table",
                        "--out", str(out)]) == 0
    trial = next(out.glob("*.mcap"))
    assert trial.name.startswith("peg_hole_printed_ensemble-m0-last-x2-")
    assert len(read_trial_info(trial).trial["agent_config"]["members"]) == 2
    assert record_main(["--agent", f"ensemble:{models[0]}", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert capsys.readouterr().err.strip().endswith("agent 'ensemble' needs two or more checkpoints: "
                                                    "--agent ensemble:PATH1,PATH2")
