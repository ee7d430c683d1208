"""Corrective data and what a learned agent sees, with real parts: DART trials, the kpam2 agent, LeRobot
datasets, ACT training, and the learned agent in a closed-loop trial.

- perturbed execution (``kpam2-record --perturb``) is deterministic and logs the expert's clean command;
- a shadow expert (``--shadow kpam2``) labels a learned agent's trial with what kpam2 commands on the same
  observations, and ``kpam2-export --labeler kpam2`` aggregates those trials with the expert's own;
- the observation the learned agent builds at run time is the exported frame of that trial, bit for bit,
  history (fine scale too), clock, contact memory and learned mode included;
- a force-target action (``--admittance``) is the expert's twist through the admittance law the learned agent runs.
"""

from __future__ import annotations

import filecmp
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from kpam2_data.imitation_features import read_feature_config
from kpam2_data.lerobot_env import offline_quiet_lerobot
from kpam2_data.lerobot_export import main as export_main, read_provenance, resample, shadow_parting
from kpam2_data.state import KEYPOINT_NAMES, observation_from_state
from kpam2_data.trial_arrays import load_vectors
from recorders.cli import main as record_main

offline_quiet_lerobot()
pytestmark = pytest.mark.slow
FPS = 50
FEATURES = ["--history", "0.1,0.3", "--elapsed", "--phases", "--contacts", "--fine", "0.0005"]


def _record(out: Path, *args: str) -> Path:
    assert record_main(["--category", "printed", "--trials", "1", "--quiet", "--no-table", "--out", str(out), *args]) == 0
    (path,) = out.glob("*.mcap")
    return path


def _relabel(path: Path, label_topic: str, options: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """kpam2's commands on the observations logged in ``path``, next to the logged labels."""
    from policies.agents import make_agent

    _, t, values, _ = load_vectors(path, ("/agent/state", label_topic))
    agent = make_agent("kpam2", options or {})
    ours = []
    for k, (tk, row) in enumerate(zip(t, values["/agent/state"])):
        obs = observation_from_state(tk, KEYPOINT_NAMES, row)
        if k == 0:
            agent.reset(obs)
        ours.append(agent.act(obs).twist)
    return np.array(ours), values[label_topic]


def test_perturbed_execution_is_deterministic_and_logs_the_clean_command(tmp_path):
    args = ["--agent", "kpam2", "--seed", "3", "--time-limit", "3", "--perturb", "linear_xy=0.004,hold=0.2"]
    a, b = _record(tmp_path / "a", *args), _record(tmp_path / "b", *args)
    assert a.name == "peg_hole_printed_kpam2-perturbed_s3_0000.mcap" and filecmp.cmp(a, b, shallow=False)
    _, t, v, _ = load_vectors(a, ("/action/keypoint_twist", "/action/executed_twist"))
    offset = v["/action/executed_twist"] - v["/action/keypoint_twist"]
    perturbed = np.linalg.norm(offset, axis=1) > 0
    assert 0.1 < perturbed.mean() < 0.9  # duty 0.5 of 15 holds: some clean, some perturbed
    holds = np.floor(t / 0.2 + 1e-6).astype(int)
    for h in np.unique(holds):  # piecewise constant: one draw per hold
        assert np.allclose(offset[holds == h], offset[holds == h][0], atol=1e-12)
    ours, logged = _relabel(a, "/action/keypoint_twist")
    assert np.allclose(ours, logged, atol=1e-9)  # the label is kpam2's own command on what it saw
    clean = _record(tmp_path / "c", "--agent", "kpam2", "--seed", "3", "--time-limit", "3")
    _, _, vc, _ = load_vectors(clean, ("/agent/state",))
    assert not np.allclose(vc["/agent/state"][-1], load_vectors(a, ("/agent/state",))[2]["/agent/state"][-1])


@pytest.fixture(scope="module")
def expert(tmp_path_factory, printed_successes):
    out = tmp_path_factory.mktemp("expert")
    shutil.copy(printed_successes[0], out / printed_successes[0].name)
    return out


@pytest.fixture(scope="module")
def policy(expert, tmp_path_factory):
    """A briefly trained ACT on the expert's trial, exported with history, clock and a learned mode."""
    from policies.imitation import main as train_main

    root = tmp_path_factory.mktemp("ds") / "expert_ds"
    assert export_main([str(expert), "--out", str(root), "--repo-id", "local/e", "--fps", str(FPS), "--quiet", *FEATURES]) == 0
    run = tmp_path_factory.mktemp("train") / "act"
    assert train_main([str(root), "--steps", "20", "--batch-size", "16", "--out", str(run), "--quiet", "--eval", str(root),
                       "--transition-weight", "10"]) == 0
    return run / "checkpoints" / "last" / "pretrained_model"


def test_shadow_expert_labels_a_learned_trial_and_the_runtime_observation_is_the_exported_frame(
        expert, policy, tmp_path, monkeypatch, stock_lerobot_train):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from policies.agents.lerobot_agent import LeRobotAgent

    seen = []
    frame_of = LeRobotAgent.observation_frame

    def spy(self, obs):  # the frames the learned agent builds at run time, as it builds them
        frame = frame_of(self, obs)
        seen.append({k: v.copy() for k, v in frame.items()})
        return frame

    monkeypatch.setattr(LeRobotAgent, "observation_frame", spy)
    learned = _record(tmp_path / "dagger", "--agent", f"lerobot:{policy}", "--shadow", "kpam2", "--split", "heldout",
                      "--seed", "11", "--time-limit", "2")
    assert learned.name.startswith("peg_hole_printed_heldout_lerobot-act-last-") and "-shadow-kpam2_s11" in learned.name
    from kpam2_data.mcap_format import read_trial_info

    info = read_trial_info(learned)
    assert info.trial["shadow"]["config"]["rate_hz"] == FPS and info.trial["agent_config"]["offline_eval"]["frames"] > 0
    assert info.trial["shadow"]["config"]["follow"] is True  # re-entrant: its phases run on what the robot does
    ours, logged = _relabel(learned, "/shadow/keypoint_twist", {"rate_hz": float(FPS), "follow": True})
    assert np.allclose(ours, logged, atol=1e-9)  # the shadow's label: kpam2 on the learner's observations

    root = tmp_path / "aggregated"
    assert export_main([str(expert), str(learned.parent), "--out", str(root), "--repo-id", "local/agg", "--fps", str(FPS),
                        "--labeler", "kpam2", "--quiet", *FEATURES]) == 0
    prov = read_provenance(root)
    assert sorted(prov.labels_from) == ["driver", "shadow"] and set(prov.labels) == {"kpam2"}
    ep = int(prov.index[prov.labels_from == "shadow"][0])
    ds = LeRobotDataset("local/agg", root=root)
    table = ds.hf_dataset.with_format("numpy")
    rows = np.flatnonzero(np.asarray(table["episode_index"]) == ep)
    assert len(rows) == len(seen) == len(logged)
    for key in ("observation.state", "observation.environment_state"):
        exported = np.asarray(table[key])[rows]
        assert np.array_equal(exported, np.stack([f[key] for f in seen])), key
    assert np.allclose(np.asarray(table["action"])[rows][:, :6], logged, atol=1e-6)
    names = ds.meta.features["action"]["names"]
    like = tmp_path / "like"  # held-out episodes for --eval: the training dataset's features, vocabulary included
    assert export_main([str(learned.parent), "--out", str(like), "--repo-id", "local/like", "--fps", str(FPS),
                        "--labeler", "kpam2", "--quiet", "--features-like", str(root)]) == 0
    assert read_feature_config(like) == read_feature_config(root) and read_feature_config(root).phases
    assert names[:6] == [f"twist.{a}" for a in ("vx", "vy", "vz", "wx", "wy", "wz")] and names[6].startswith("phase.")

    stock_lerobot_train("local/agg", root, tmp_path / "stock")  # the aggregated dataset trains with stock LeRobot

    # --shadow-horizon: the shadowed episode ends where the learner stopped following its shadow (this briefly
    # trained learner never follows kpam2's approach: parted at once, not exported), the rest as before
    _, t, v, _ = load_vectors(learned, ("/action/keypoint_twist", "/shadow/keypoint_twist"))
    both = resample(t, np.hstack([v["/action/keypoint_twist"], v["/shadow/keypoint_twist"]]), FPS, learned)
    assert shadow_parting(both[:, :3], both[:, 6:9], FPS, 0.04) < FPS
    horizon = ["--labeler", "kpam2", "--quiet", "--shadow-horizon", "0.04", *FEATURES]
    assert export_main([str(expert), str(learned.parent), "--out", str(tmp_path / "cut0"), "--repo-id", "local/cut0",
                        "--fps", str(FPS), *horizon]) == 0
    assert list(read_provenance(tmp_path / "cut0").labels_from) == ["driver"]
    import kpam2_data.lerobot_export as export_module

    monkeypatch.setattr(export_module, "shadow_parting", lambda *a: 60)  # parted at frame 60: its first 60 frames
    assert export_main([str(expert), str(learned.parent), "--out", str(tmp_path / "cut"), "--repo-id", "local/cut",
                        "--fps", str(FPS), *horizon]) == 0
    prov_cut = read_provenance(tmp_path / "cut")
    shadowed = prov_cut.labels_from == "shadow"
    assert int(prov_cut.n_frames[shadowed].iloc[0]) == 60
    rows_cut = LeRobotDataset("local/cut", root=tmp_path / "cut").hf_dataset.with_format("numpy")
    sel = np.asarray(rows_cut["episode_index"]) == int(prov_cut.index[shadowed][0])
    for key in ("observation.state", "action"):
        assert np.array_equal(np.asarray(rows_cut[key])[sel], np.asarray(table[key])[rows][:60]), key


def test_a_shadowed_episode_ends_where_the_driver_has_not_followed_its_shadow_for_the_horizon():
    fps, lift = 50, np.array([0.0, 0.0, 0.047])
    shadow = np.tile([0.0, 0.0, -0.003], (100, 1))
    driver = shadow + 0.004  # a few mm/s off: following
    shadow[30:] = lift  # the shadow lifts from frame 30, the driver stays pressed on the surface
    assert shadow_parting(driver, shadow, fps, 1.0) == 30
    assert shadow_parting(driver[:70], shadow[:70], fps, 1.0) == 70  # parted for under a second: all kept
    approach = np.tile([-0.041, -0.041, -0.015], (100, 1))  # kpam2's approach, the learner 25% slower: following
    assert shadow_parting(0.75 * approach, approach, fps, 0.1) == 100


def test_mixed_rollouts_execute_the_learner_in_some_holds_and_log_the_experts_label(policy, tmp_path, capsys):
    assert record_main(["--agent", "kpam2", "--shadow", f"lerobot:{policy}", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()  # a learned shadow ticks at its dataset's rate, so must the driver
    assert f"the driving agent at 100 Hz: set --agent-option rate_hz={FPS}" in err and "\n" not in err
    args = ["--agent", "kpam2", "--agent-option", f"rate_hz={FPS}", "--shadow", f"lerobot:{policy}", "--seed", "4",
            "--time-limit", "2", "--perturb", "source=shadow,duty=0.5,hold=0.2"]
    a, b = _record(tmp_path / "a", *args), _record(tmp_path / "b", *args)
    assert "-perturbed-shadow-lerobot-act-last-" in a.name and filecmp.cmp(a, b, shallow=False)
    topics = ("/action/keypoint_twist", "/action/executed_twist", "/shadow/keypoint_twist")
    _, t, v, _ = load_vectors(a, topics)
    label, executed, learner = (v[k] for k in topics)
    ran_learner = np.all(np.isclose(executed, learner, atol=1e-12), axis=1)
    ran_expert = np.all(np.isclose(executed, label, atol=1e-12), axis=1)
    assert np.all(ran_learner | ran_expert) and 0.1 < ran_learner.mean() < 0.9
    holds = np.floor(t / 0.2 + 1e-6).astype(int)
    for h in np.unique(holds):  # whole holds: the learner's or the expert's
        assert ran_learner[holds == h].all() or ran_expert[holds == h].all()
    ours, logged = _relabel(a, "/action/keypoint_twist", {"rate_hz": float(FPS)})
    assert np.allclose(ours, logged, atol=1e-9)  # the label is kpam2's own command on what it saw


def test_handed_over_at_a_phase_the_learner_drives_on_with_the_history_it_would_have_had(policy, tmp_path):
    from kpam2_data.trial_arrays import load_trial
    from policies.agents import make_agent

    args = ["--seed", "4", "--time-limit", "2.5"]
    handed = _record(tmp_path / "h", "--agent", f"handover:{policy}", "--agent-option", "from_phase=touch", *args)
    assert handed.name.startswith("peg_hole_printed_handover-act-last-")
    expert = _record(tmp_path / "k", "--agent", "kpam2", "--agent-option", f"rate_hz={FPS}", *args)
    topics = ("/agent/state", "/action/keypoint_twist")
    _, t, v, _ = load_vectors(handed, topics)
    _, _, v_expert, _ = load_vectors(expert, topics)
    phases, expert_phases = load_trial(handed).phases, load_trial(expert).phases
    t_hand = next(tp for tp, p, _ in phases if p.startswith("learned:"))
    k_hand = int(np.searchsorted(t, t_hand - 1e-9))
    assert 10 < k_hand < len(t) - 10 and all(p.startswith("learned:") for tp, p, _ in phases if tp >= t_hand)
    # until the handover the trial is kpam2's at the checkpoint's rate, bit for bit
    assert np.array_equal(v["/action/keypoint_twist"][:k_hand], v_expert["/action/keypoint_twist"][:k_hand])
    assert [p for tp, p, _ in phases if tp < t_hand] == [p for tp, p, _ in expert_phases if tp < t_hand]
    assert next(p for tp, p, _ in expert_phases if tp >= t_hand - 1e-9) == "touch"
    # from it on, the learned agent's commands, given every observation from the first tick and the
    # expert's phase as its mode's memory until the handover
    learner = make_agent(f"lerobot:{policy}")
    ours = []
    for k, (tk, row) in enumerate(zip(t, v["/agent/state"])):
        obs = observation_from_state(tk, KEYPOINT_NAMES, row)
        if k == 0:
            learner.reset(obs)
        frame = learner.observation_frame(obs)
        if k < k_hand:
            learner.phase = next(p for tp, p, _ in reversed(expert_phases) if tp <= tk + 1e-9)
            continue
        if k == k_hand:
            learner.policy.reset()
        ours.append(learner.act_on(frame).twist)
    assert np.allclose(ours, v["/action/keypoint_twist"][k_hand:], atol=1e-6)
    assert not np.allclose(ours, v_expert["/action/keypoint_twist"][k_hand:len(t)], atol=1e-4)


def test_with_expert_mode_the_learned_modes_memory_is_the_experts_phase(policy, expert):
    from policies.agents import make_agent

    _, t, v, _ = load_vectors(next(expert.glob("*.mcap")), ("/agent/state",))
    agent = make_agent(f"handover:{policy}", {"from_phase": "touch", "expert_mode": True})
    assert agent.expert.config.follow and agent.rate_hz == FPS
    differs = 0
    for k, (tk, row) in enumerate(zip(t[::2], v["/agent/state"][::2])):  # a kpam2 trial at the checkpoint's 50 Hz
        obs = observation_from_state(tk, KEYPOINT_NAMES, row)
        if k == 0:
            agent.reset(obs)
        out = agent.act(obs)
        if agent.learning:
            assert agent.learner.phase == agent.expert.phase  # not the learner's own prediction
            differs += out.phase != f"learned:act:{agent.expert.phase}"
    assert agent.learning and differs > 0


def _preprocessed_batches(agent, trial: Path, n: int) -> list[dict]:
    """The learned agent's preprocessed batches of the first ``n`` ticks of a recorded trial, as it builds them
    (reset at the first tick; its feature history carried from tick to tick)."""
    import torch
    from lerobot.policies.utils import prepare_observation_for_inference

    _, t, v, _ = load_vectors(trial, ("/agent/state",))
    batches = []
    with torch.inference_mode():
        for k, (tk, row) in enumerate(zip(t[:n], v["/agent/state"][:n])):
            obs = observation_from_state(tk, KEYPOINT_NAMES, row)
            if k == 0:
                agent.reset(obs)
            frame = prepare_observation_for_inference(dict(agent.observation_frame(obs)), torch.device("cpu"))
            batches.append(agent.pre(frame))
    return batches


def test_the_act_model_called_directly_gives_lerobots_select_action_bit_for_bit(policy, expert):
    """The learned agent calls a frozen trace of an ACT model that predicts every tick (no per-call eval(), no
    Python per module call): the numbers of LeRobot's select_action."""
    import torch
    from policies.agents import make_agent

    agent = make_agent(f"lerobot:{policy}")
    assert agent._act_direct
    ours, stock = [], []
    with torch.inference_mode():
        for batch in _preprocessed_batches(agent, next(expert.glob("*.mcap")), 80):
            ours.append(agent.select_action(batch).numpy().copy())
            stock.append(agent.policy.select_action(batch).numpy().copy())
    assert np.array_equal(ours, stock) and np.ptp(np.array(ours)[:, 0, 0]) > 0


@pytest.mark.parametrize("k", [0.0, 0.5])
def test_temporal_ensembling_averages_what_every_overlapping_chunk_predicted_for_the_tick(policy, expert, k):
    """``--agent-option temporal_ensemble=K``: each tick's action is the mean of the chunks still overlapping
    it, weighted exp(-K i) with i = 0 the oldest (recomputed here from the model's chunks)."""
    import torch
    from policies.agents import make_agent

    agent = make_agent(f"lerobot:{policy}", {"temporal_ensemble": k})
    assert not agent._act_direct
    chunks, ours = [], []
    with torch.inference_mode():
        for batch in _preprocessed_batches(agent, next(expert.glob("*.mcap")), 30):
            chunks.append(agent.policy.model(batch)[0][0].numpy().copy())
            ours.append(agent.select_action(batch)[0].numpy().copy())
    size = len(chunks[0])
    for j in range(len(chunks)):
        starts = range(max(0, j - size + 1), j + 1)  # oldest first
        w = np.exp(-k * np.arange(len(starts)))
        want = sum(wi * chunks[s][j - s] for wi, s in zip(w, starts)) / w.sum()
        assert np.allclose(ours[j], want, atol=1e-5), j
    assert not np.allclose(ours[size:], [c[0] for c in chunks[size:]], atol=1e-5)  # not the newest chunk's first


def test_a_bad_temporal_ensemble_option_is_one_line(policy, tmp_path, capsys):
    assert record_main(["--agent", f"lerobot:{policy}", "--agent-option", "temporal_ensemble=fast",
                        "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "temporal_ensemble must be a number" in err and "\n" not in err


@pytest.mark.parametrize("args, message", [
    (["--perturb", "linear_xy=fast"], "--perturb linear_xy: 'fast' is not a number"),
    (["--perturb", "speed=1"], "expected KEY=VALUE with KEY one of"),
    (["--perturb", "duty=2"], "duty must be between 0 and 1"),
    (["--shadow", "nobody"], "--shadow: unknown agent 'nobody'"),
    (["--shadow-option", "tilt_deg=5"], "--shadow-option needs --shadow"),
    (["--shadow", "kpam2"], "the shadow agent is the driving agent itself"),
    (["--perturb", "source=learner"], "--perturb source: 'learner' is not one of noise, shadow"),
    (["--perturb", "source=shadow"], "--perturb source=shadow needs --shadow"),
    (["--agent", "handover"], "agent 'handover' needs a checkpoint"),
    (["--agent", "handover:/no/such/run"], "lerobot checkpoint /no/such/run: no such folder"),
    (["--agent", "handover:/no/such/run", "--task", "wiping"], "agent 'handover' does not serve task 'wiping'"),
])
def test_bad_corrective_options_are_one_line(args, message, tmp_path, capsys):
    assert record_main(["--agent", "kpam2", "--out", str(tmp_path / "x"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and not (tmp_path / "x").exists()


def test_bad_export_features_are_one_line(expert, tmp_path, capsys):
    assert export_main([str(expert), "--out", str(tmp_path / "d"), "--repo-id", "local/d", "--history", "0.1,-2"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--history '0.1,-2'" in err and "\n" not in err and not (tmp_path / "d").exists()
    assert export_main([str(expert), "--out", str(tmp_path / "d"), "--repo-id", "local/d", "--fine", "-1",
                        "--history", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--fine -1: the fine scale must be" in err and "\n" not in err and not (tmp_path / "d").exists()
    assert export_main([str(expert), "--out", str(tmp_path / "d"), "--repo-id", "local/d", "--admittance", "-0.004"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--admittance -0.004: the admittance must be" in err and "\n" not in err and not (tmp_path / "d").exists()
    assert export_main([str(expert), "--out", str(tmp_path / "d"), "--repo-id", "local/d", "--features-like",
                        str(expert)]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a LeRobot dataset" in err and "\n" not in err and not (tmp_path / "d").exists()
    assert export_main([str(expert), "--out", str(tmp_path / "d"), "--repo-id", "local/d", "--shadow-horizon", "-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--shadow-horizon must be a number of seconds" in err and "\n" not in err and not (tmp_path / "d").exists()


def test_force_target_actions_are_the_experts_twist_through_the_law_the_learned_agent_runs(expert, tmp_path):
    """``--admittance``: the exported linear action is the force target whose law gives the expert's twist on the
    filtered force; a policy trained on it commands that law's twist on the force it filters itself."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.utils import prepare_observation_for_inference
    from kpam2_data.imitation_features import FORCE_TARGET_NAMES, filtered_forces, twist_of_force_targets
    from policies.agents import make_agent
    from policies.imitation import main as train_main

    k = 0.004
    roots = {name: tmp_path / name for name in ("twist", "force")}
    assert export_main([str(expert), "--out", str(roots["twist"]), "--repo-id", "local/t", "--quiet"]) == 0
    assert export_main([str(expert), "--out", str(roots["force"]), "--repo-id", "local/f", "--quiet",
                        "--admittance", str(k), "--history", "0.1"]) == 0
    tables = {n: LeRobotDataset(f"local/{n[0]}", root=r).hf_dataset.with_format("numpy") for n, r in roots.items()}
    names = LeRobotDataset("local/f", root=roots["force"]).meta.features["action"]["names"]
    assert names[:3] == list(FORCE_TARGET_NAMES) and names[3:6] == ["twist.wx", "twist.wy", "twist.wz"]
    twist, target = (np.asarray(tables[n]["action"]) for n in ("twist", "force"))
    env = np.asarray(tables["force"]["observation.environment_state"])
    force = filtered_forces(env[:, :3], FPS)
    assert np.allclose(twist_of_force_targets(target[:, :3], force, k), twist[:, :3], atol=1e-6)
    assert np.array_equal(target[:, 3:], twist[:, 3:])
    slide = np.abs(twist[:, 2]) > 1e-4
    assert np.ptp(target[slide, 2]) > 1.0  # not the twist scaled: the force's own part is in it

    run = tmp_path / "act"
    assert train_main([str(roots["force"]), "--steps", "20", "--batch-size", "16", "--out", str(run), "--quiet",
                       "--eval", str(roots["force"])]) == 0
    model = run / "checkpoints" / "last" / "pretrained_model"
    offline = json.loads((model / "kpam2_agent.json").read_text())["offline_eval"]  # read as twists, in mm/s
    assert offline["label_speed_mm_s_mean"] == pytest.approx(np.linalg.norm(twist[:, :3], axis=1).mean() * 1e3, rel=1e-4)
    trial = _record(tmp_path / "drive", "--agent", f"lerobot:{model}", "--seed", "3", "--time-limit", "1.5")
    _, t, v, _ = load_vectors(trial, ("/agent/state", "/action/keypoint_twist"))
    learner = make_agent(f"lerobot:{model}")
    raw, frames = [], []
    for j, (tj, row) in enumerate(zip(t, v["/agent/state"])):
        obs = observation_from_state(tj, KEYPOINT_NAMES, row)
        if j == 0:
            learner.reset(obs)
        frame = learner.observation_frame(obs)
        frames.append(frame["observation.environment_state"])
        with learner._torch.inference_mode():  # the policy's own output, through LeRobot's API
            batch = prepare_observation_for_inference(frame, learner._torch.device("cpu"))
            raw.append(learner.post(learner.policy.select_action(learner.pre(batch))).squeeze(0).numpy())
    raw = np.array(raw, dtype=float)
    law = twist_of_force_targets(raw[:, :3], filtered_forces(np.array(frames)[:, :3], FPS), k)
    speed = np.linalg.norm(law, axis=1, keepdims=True)
    law = law * np.minimum(1.0, learner.config.max_speed / np.maximum(speed, 1e-12))
    assert np.allclose(v["/action/keypoint_twist"][:, :3], law, atol=1e-6)
    assert np.abs(raw[:, 2]).max() > 0.1 and np.abs(v["/action/keypoint_twist"][:, :3]).max() <= 0.05 + 1e-9


def test_the_contact_memory_counts_touches_and_a_bounce_is_one():
    from kpam2_data.imitation_features import FeatureBuilder, FeatureConfig, env_names

    config = FeatureConfig(contacts=True)
    names = env_names(config)
    builder = FeatureBuilder(config, 50.0)
    force = [0.2] * 5 + [3.0] * 10 + [0.1] * 2 + [3.0] * 10 + [0.1] * 10 + [2.0] * 3  # touch, bounce, lift, touch
    rows = []
    for k, f in enumerate(force):
        pose = np.zeros(9, dtype=np.float32)
        pose[0] = 0.001 * k  # the keypoint slides 1 mm per frame along x
        rows.append(builder.step(k / 50.0, pose, np.array([0, 0, f, 0, 0, 0], dtype=np.float32))[1])
    mem = {n: np.array([r[names.index(n)] for r in rows]) for n in ("contact.on", "contact.count", "contact.time",
                                                                    "contact.dp.x")}
    assert mem["contact.count"].tolist() == [0] * 5 + [1] * 32 + [2] * 3  # the 2-frame bounce (40 ms) is no new contact
    assert mem["contact.on"].tolist() == [0] * 5 + [1] * 27 + [0] * 5 + [1] * 3  # off 0.1 s after it fell
    assert np.allclose(mem["contact.time"][[4, 5, 20, 27, 32, 36, 37]], [0.08, 0.0, 0.3, 0.44, 0.1, 0.18, 0.0], atol=1e-6)
    assert np.allclose(mem["contact.dp.x"][[4, 5, 30, 37, 39]], [0.0, 0.0, 0.025, 0.0, 0.002], atol=1e-6)
    assert FeatureConfig.from_dict(config.as_dict()) == config
    # where each contact touched: the lever arm r of tau = r x f (the part across the force), per contact
    builder = FeatureBuilder(config, 50.0)
    r1, r2, f = np.array([0.01, -0.02, 0.0]), np.array([-0.03, 0.0, 0.0]), np.array([0.0, 0.0, 3.0])
    for k, r in enumerate([None] * 3 + [r1] * 10 + [None] * 10 + [r2] * 4):
        wrench = np.zeros(6, dtype=np.float32) if r is None else np.concatenate([f, np.cross(r, f)]).astype(np.float32)
        env = builder.step(k / 50.0, np.zeros(9, dtype=np.float32), wrench)[1]
    arm = {key: env[[names.index(f"{key}.r.{a}") for a in "xyz"]] for key in ("contact", "contact1", "contact2", "contact3")}
    assert np.allclose(arm["contact1"], r1, atol=1e-6) and np.allclose(arm["contact2"], r2, atol=1e-6)
    assert np.allclose(arm["contact"], r2, atol=1e-6) and not np.any(arm["contact3"])  # not made yet: zero


def test_fine_displacements_are_the_lags_displacements_squashed_at_their_scale():
    from kpam2_data.imitation_features import FeatureBuilder, FeatureConfig, env_names

    config = FeatureConfig(history=(0.1,), fine=0.0005)
    names = env_names(config)
    builder = FeatureBuilder(config, 50.0)
    for k in range(10):
        pose = np.zeros(9, dtype=np.float32)
        pose[2] = -0.0001 * k  # sinking 0.1 mm per frame
        env = builder.step(k / 50.0, pose, np.zeros(6, dtype=np.float32))[1]
    dz = env[names.index("dp.z@-0.1s")]
    assert np.isclose(dz, -0.0005, atol=1e-7)  # 5 frames back
    assert np.isclose(env[names.index("fine.dp.z@-0.1s")], np.tanh(dz / 0.0005), atol=1e-6)
    assert FeatureConfig.from_dict(config.as_dict()) == config
    with pytest.raises(ValueError, match="fine scale"):
        FeatureConfig(fine=0.001)  # no lags to apply it to


def test_transition_weights_mark_the_frames_around_each_change_of_the_labelled_phase():
    from policies.windows import transition_weights

    names = ["twist.vx", "phase.approach", "phase.touch"]
    labels = [0, 0, 0, 1, 1, 1, 1, 0, 0, 0]  # approach -> touch at 3; a new episode starts at 7 (no change counted)
    action = np.zeros((10, 3), dtype=np.float32)
    action[np.arange(10), 1 + np.array(labels)] = 1.0
    episode = np.array([0] * 7 + [1] * 3)
    w = transition_weights(action, names, episode, 8.0, span=2)
    assert w.tolist() == [1, 8, 8, 8, 8, 1, 1, 1, 1, 1]
    assert transition_weights(action, names, episode, 1.0) is None
    assert transition_weights(action[:, :1], names[:1], episode, 8.0) is None


def test_keyframe_weights_mark_the_frames_around_the_largest_action_changes_within_an_episode():
    from policies.windows import keyframe_weights, sampling_weights

    names = ["twist.vx", "twist.vy", "phase.slide"]
    # a slide at 10 mm/s stopped at frame 4; a new episode at 8 starts still (its jump from frame 7 is no change)
    vx = [-0.01, -0.01, -0.01, -0.01, 0.0, 0.0, 0.0, 0.0, -0.01, -0.01]
    action = np.zeros((10, 3))
    action[:, 0] = vx
    action[:, 2] = [1, 0] * 5  # the phase dimension flips every frame: left out of the change
    episode = np.array([0] * 8 + [1] * 2)
    std = np.array([0.005, 0.005, 0.1])
    w = keyframe_weights(action, names, episode, std, 6.0, quantile=0.5, span=2)
    assert w.tolist() == [1, 1, 6, 6, 6, 6, 1, 1, 1, 1]  # the two frames before the stop and two from it
    assert keyframe_weights(action, names, episode, std, 1.0) is None
    assert sampling_weights(None, w).tolist() == w.tolist() and sampling_weights(None, None) is None
    assert sampling_weights(w, w).tolist() == (w * w).tolist()


def test_frame_batches_draw_by_weight_and_any_prefix_of_them_is_the_same():
    from policies.windows import FrameBatches

    weights = np.array([0.0, 1.0, 3.0, 0.0, 4.0])
    ten = list(FrameBatches(5, 64, 10, seed=3, weights=weights))
    assert len(ten) == 10 and all(len(b) == 64 for b in ten)
    frames = np.concatenate(ten)
    assert set(frames.tolist()) <= {1, 2, 4}  # a frame of weight 0 is never drawn
    np.testing.assert_allclose(np.bincount(frames, minlength=5) / len(frames), weights / weights.sum(), atol=0.05)
    # a shorter run draws the longer one's first batches; skipping k batches leaves the rest of them
    assert list(FrameBatches(5, 64, 4, seed=3, weights=weights)) == ten[:4]
    assert list(FrameBatches(5, 64, 10, seed=3, weights=weights, skip=6)) == ten[6:]
    assert len(FrameBatches(5, 64, 10, seed=3, skip=6)) == 4
    assert list(FrameBatches(5, 64, 10, seed=4, weights=weights)) != ten
    uniform = np.concatenate(list(FrameBatches(5, 64, 10, seed=3)))
    assert set(uniform.tolist()) == {0, 1, 2, 3, 4}


def test_the_report_sets_a_learned_agent_beside_kpam2_on_the_same_draws(policy, tmp_path):
    from reports.cli import main as report_main

    runs = tmp_path / "runs"
    common = ["--category", "printed", "--split", "heldout", "--seed", "21", "--trials", "2", "--time-limit", "1",
              "--quiet", "--no-table", "--out", str(runs)]
    assert record_main(["--agent", f"lerobot:{policy}", *common]) == 0
    assert record_main(["--agent", "kpam2", *common]) == 0
    assert record_main(["--agent", "kpam2", *common[:5], "22", *common[6:]]) == 0  # a draw the learner never ran
    assert report_main([str(runs), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    md = (tmp_path / "report" / "report.md").read_text()
    section = md[md.index("Learned agents vs the expert"):]
    section = section[:section.index("\n## ", 1)] if "\n## " in section[1:] else section
    table, per_instance = section.split("**Per instance**")
    rows = [line for line in table.splitlines() if line.startswith("|") and "2/2" in line]
    assert "| learned: #failure/#trial | kpam2: #failure/#trial |" in per_instance
    assert len(rows) == 2 and any("| kpam2 |" in r for r in rows)  # both on the 2 common draws, not kpam2's third
    offline = json.loads((policy / "kpam2_agent.json").read_text())["offline_eval"]["linear_error_mm_s_median"]
    assert f"{offline:.1f}" in rows[0] + rows[1]


def test_the_report_lists_the_draws_learned_agents_fail_together(policy, tmp_path):
    from reports.cli import main as report_main

    runs = tmp_path / "runs"
    common = ["--category", "printed", "--split", "heldout", "--seed", "23", "--time-limit", "1", "--quiet",
              "--no-table", "--out", str(runs)]
    assert record_main(["--agent", f"lerobot:{policy}", "--trials", "2", *common]) == 0
    assert record_main(["--agent", f"ensemble:{policy},{policy}", "--trials", "2", *common]) == 0
    assert record_main(["--agent", "kpam2", "--trials", "1", *common]) == 0  # kpam2 on draw 0 only
    assert report_main([str(runs), "--out", str(tmp_path / "report"), "--quiet"]) == 0
    md = (tmp_path / "report" / "report.md").read_text()
    section = md[md.index("## Draws the learned agents fail together"):]
    section = section[:section.index("\n## ", 1)]
    # 1 s is too short for anyone: both learned agents fail both draws, kpam2 times out on its one
    assert "2 of 2 draws that two or more learned agents ran were failed by at least half of them; they hold 4 of the 4" in section
    rows = [line for line in section.splitlines() if line.startswith("| peg_hole")]
    assert len(rows) == 2 and all("| 2/2 |" in r for r in rows)
    assert rows[0].startswith("| peg_hole | printed | 23 | 0 |") and rows[0].endswith("| timeout |")
    assert rows[1].startswith("| peg_hole | printed | 23 | 1 |") and rows[1].endswith("| - |")


def test_shared_failures_counts_each_draw_over_the_learned_agents_that_ran_it():
    import pandas as pd

    from reports.learned import shared_failures

    def trial(agent, index, success, reason="success", duration=30.0):
        return {"status": "ok", "agent": agent, "agent_spec": agent if agent != "kpam2" else "kpam2", "task": "peg_hole",
                "category": "lego", "seed": 5, "index": index, "instance.split": "heldout", "instance.instance_id": "b",
                "success": success, "reason": reason, "duration_s": duration}
    a, b, c = "lerobot:m/1", "lerobot:m/2", "ensemble:m/1,m/2"
    df = pd.DataFrame([trial(a, 0, False, "timeout"), trial(b, 0, False, "jammed"), trial(c, 0, False, "timeout"),
                       trial(a, 1, False, "timeout"), trial(b, 1, True), trial(c, 1, True),  # 1 of 3: not shared
                       trial(a, 2, False, "timeout"), trial(b, 2, False, "timeout"),  # 2 of the 2 that ran it
                       trial(a, 3, False, "timeout"),  # one learned agent only: not counted
                       trial("kpam2", 0, True, duration=21.25), trial("kpam2", 1, False, "timeout")])
    table, line = shared_failures(df)
    assert line == ("2 of 3 draws that two or more learned agents ran were failed by at least half of them; "
                    "they hold 5 of the 6 learned failures")
    assert table["index"].tolist() == [0, 2] and table["learned agents failed"].tolist() == ["3/3", "2/2"]
    assert table["their reasons"].tolist() == ["jammed, timeout", "timeout"]
    assert table["kpam2"].tolist() == ["success, 21.2 s", "-"]
    assert shared_failures(df[df["agent"].isin([a, "kpam2"])]) is None  # one learned agent: nothing to share
