"""A checkpoint's offline action error: teacher-forced on episodes of a dataset (held-out expert trials).

Each episode is fed frame by frame, in order, through the checkpoint's own preprocessor,
``select_action`` (its chunk queue and observation history reset per episode, as in a trial) and
postprocessor; the predicted action is compared with the episode's label. Beside the closed-loop failure
rate this tells a model that cannot fit (large error here) from one that fits and drifts once its own
errors take it off the expert's states (small error here, failures there).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kpam2_data.imitation_features import filtered_forces, read_feature_config, twist_of_force_targets
from policies.dataset import DatasetError, load_columns


class EvalError(Exception):
    pass


def _episodes(dataset_dir: Path):
    try:
        meta, columns, episode_index = load_columns(dataset_dir, f"local/{dataset_dir.name}")
    except DatasetError as err:
        raise EvalError(str(err)) from None
    starts = np.r_[0, np.flatnonzero(np.diff(episode_index)) + 1]
    ends = np.r_[starts[1:], len(episode_index)]
    return meta, columns, list(zip(starts.tolist(), ends.tolist()))


def offline_action_error(model_dir: Path, dataset_dir: Path, max_episodes: int = 8, max_frames: int = 4000) -> dict:
    """Linear-twist error (mm/s: median and mean of the per-frame norm), its cosine with the label, the
    angular error (rad/s, mean) and the labels' mean linear speed, over up to ``max_episodes`` episodes. A
    force-target action (``kpam2-export --admittance``) is compared as the twists its law gives, prediction
    and label on the same filtered force."""
    import torch
    from lerobot.policies.utils import prepare_observation_for_inference

    from policies.agents.lerobot_agent import LeRobotAgent, LeRobotAgentConfig, checkpoint_features

    agent = LeRobotAgent(LeRobotAgentConfig(), Path(model_dir))
    if checkpoint_features(Path(model_dir)) != read_feature_config(dataset_dir):
        raise EvalError(f"{dataset_dir}: exported with other features than the checkpoint was trained on")
    meta, columns, episodes = _episodes(dataset_dir)
    k_adm = agent.features.config.admittance
    keys = ("observation.state", "observation.environment_state")
    lin_err, ang_err, cos, speed = [], [], [], []
    for start, end in episodes[:max_episodes]:
        agent.policy.reset()
        agent.pre.reset()
        agent.post.reset()
        stop = min(end, start + max_frames)
        if k_adm:
            force = filtered_forces(columns["observation.environment_state"][start:stop, :3], meta.fps)
        for k in range(start, stop):
            frame = {key: columns[key][k] for key in keys}
            with torch.inference_mode():
                batch = prepare_observation_for_inference(frame, torch.device("cpu"))
                pred = agent.post(agent.select_action(agent.pre(batch))).squeeze(0).cpu().numpy()
            label = columns["action"][k].copy()
            if k_adm:
                pred[:3] = twist_of_force_targets(pred[:3], force[k - start], k_adm)
                label[:3] = twist_of_force_targets(label[:3], force[k - start], k_adm)
            lin_err.append(np.linalg.norm(pred[:3] - label[:3]))
            ang_err.append(np.linalg.norm(pred[3:6] - label[3:6]))
            n = np.linalg.norm(pred[:3]) * np.linalg.norm(label[:3])
            if n > 1e-12:
                cos.append(float(pred[:3] @ label[:3]) / n)
            speed.append(np.linalg.norm(label[:3]))
    if not lin_err:
        raise EvalError(f"{dataset_dir}: no frame to evaluate on")
    return {"dataset": str(Path(dataset_dir).resolve()), "episodes": min(len(episodes), max_episodes),
            "frames": len(lin_err), "linear_error_mm_s_median": float(np.median(lin_err) * 1e3),
            "linear_error_mm_s_mean": float(np.mean(lin_err) * 1e3), "linear_cosine_mean": float(np.mean(cos)) if cos else None,
            "angular_error_rad_s_mean": float(np.mean(ang_err)), "label_speed_mm_s_mean": float(np.mean(speed) * 1e3)}


def write_offline_eval(model_dir: Path, result: dict) -> None:
    """Into kpam2-train's note beside the checkpoint, where the learned agent's trial metadata picks it up."""
    from policies.agents.lerobot_agent import AGENT_INFO

    note_path = Path(model_dir) / AGENT_INFO
    note = json.loads(note_path.read_text()) if note_path.is_file() else {}
    note["offline_eval"] = result
    note_path.write_text(json.dumps(note, indent=2))
