"""A learned agent: a LeRobot checkpoint behind the same interface as the hand-written agents.

    kpam2-record --agent lerobot:runs/train_act/checkpoints/last/pretrained_model ...

The checkpoint is a stock LeRobot ``pretrained_model/`` folder (``kpam2-train`` writes one; so does
``lerobot-train`` on a kpam2 dataset). Each tick the observation is laid out as the dataset was
(``observation.state`` = the oriented keypoints, ``observation.environment_state`` = the keypoint
wrench and the history and clock features the dataset was exported with, built by the same
``kpam2_data.imitation_features.FeatureBuilder``), goes through the checkpoint's own preprocessor, ``select_action`` (which keeps the action
chunk / observation history and hands out one action per call) and its postprocessor. The agent
runs at the dataset's fps; for a wrench-action task (wiping) its action is the twist and then the wrench;
for a task that lets its object go (place) a ``release`` dimension over ``release_threshold`` says the agent
is done. A policy whose dataset gives the linear twist as a force target (``kpam2-export --admittance``)
has it turned into the twist by that admittance law on the agent's own filtered force each tick.
Weights load from safetensors only.
"""

from __future__ import annotations

import contextlib
import io
import json
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from kpam2_data.imitation_features import (FeatureBuilder, FeatureConfig, learned_action_names, predicted_phase,
                                           read_feature_config, twist_of_force_targets)
from kpam2_data.lerobot_env import offline_quiet_lerobot
from kpam2_data.state import AgentOutput, KeypointObservation
from kpam2_data.tasks import RELEASE_ACTION
from policies.agents.base import AgentBase, AgentError, register_agent

AGENT_INFO = "kpam2_agent.json"  # written beside the checkpoint by kpam2-train: fps and feature names


@dataclass(frozen=True)
class LeRobotAgentConfig:
    device: str = "cpu"
    threads: int = 1  # torch threads: trials run one per worker process
    max_speed: float = 0.05  # m/s, the commanded linear speed is clipped to this (safety limit)
    max_angular_speed: float = 0.5  # rad/s
    max_force: float = 30.0  # N: a commanded wrench's force is clipped to this (wrench-action tasks)
    release_threshold: float = 0.5  # a release task's policy is done once its release output passes this
    # ACT only: LeRobot's temporal ensembling (ACT paper, Algorithm 2): each tick's action is the weighted
    # mean of what every chunk still overlapping this tick predicted for it, weights exp(-k i), i = 0 the
    # oldest (the paper's k: 0.01). None: the newest chunk's first action, as trained.
    temporal_ensemble: float | None = None


def _training_dataset(path: Path) -> Path | None:
    """The dataset named in LeRobot's train_config.json, where it is still there."""
    train_config = path / "train_config.json"
    if train_config.is_file():
        root = (json.loads(train_config.read_text()).get("dataset") or {}).get("root")
        if root and (Path(root) / "meta" / "info.json").is_file():
            return Path(root)
    return None


def checkpoint_note(path: Path) -> dict | None:
    """kpam2-train's note beside the checkpoint (``AGENT_INFO``), None for a checkpoint of another trainer."""
    info = path / AGENT_INFO
    return json.loads(info.read_text()) if info.is_file() else None


def checkpoint_fps(path: Path, note: dict | None = None) -> float:
    """The control rate the policy was trained at: from kpam2-train's note, else from the training
    dataset named in LeRobot's train_config.json."""
    note = note if note is not None else checkpoint_note(path)
    if note is not None:
        return float(note["fps"])
    root = _training_dataset(path)
    if root is not None:
        return float(json.loads((root / "meta" / "info.json").read_text())["fps"])
    raise AgentError(f"{path}: cannot tell the policy's control rate (no {AGENT_INFO}, no readable training dataset)")


def checkpoint_features(path: Path, note: dict | None = None) -> FeatureConfig:
    """The observation features the policy was trained on: kpam2-train's note, else its training dataset's."""
    note = note if note is not None else checkpoint_note(path)
    if note is not None:
        return FeatureConfig.from_dict(note.get("feature_config"))
    root = _training_dataset(path)
    return read_feature_config(root) if root is not None else FeatureConfig()


def checkpoint_action_names(path: Path, note: dict | None = None) -> list[str]:
    """The names of the policy's action dimensions: kpam2-train's note, else its training dataset's."""
    note = note if note is not None else checkpoint_note(path)
    if note is not None:
        return list((note.get("features") or {}).get("action") or [])
    root = _training_dataset(path)
    if root is None:
        return []
    return list(json.loads((root / "meta" / "info.json").read_text())["features"]["action"].get("names") or [])


class LeRobotAgent(AgentBase):
    def __init__(self, config: LeRobotAgentConfig, path: Path):
        offline_quiet_lerobot()
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        self.config, self.path = config, path
        self.name = f"lerobot:{path}"
        if not (path / "config.json").is_file() or not (path / "model.safetensors").is_file():
            raise AgentError(f"{path}: not a LeRobot pretrained_model folder (needs config.json and model.safetensors)")
        torch.set_num_threads(config.threads)
        self.note = checkpoint_note(path)
        self.rate_hz = checkpoint_fps(path, self.note)
        self.features = FeatureBuilder(checkpoint_features(path, self.note), self.rate_hz)
        names = checkpoint_action_names(path, self.note)
        # a task that lets its object go: the policy says when (its ``release`` dimension, kpam2_data.tasks)
        self.release_index = names.index(RELEASE_ACTION) if RELEASE_ACTION in names else None
        try:
            pcfg = PreTrainedConfig.from_pretrained(path)
            pcfg.device = config.device
            _set_temporal_ensemble(pcfg, config.temporal_ensemble)
            with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints "Loading weights from local directory"
                self.policy = get_policy_class(pcfg.type).from_pretrained(path, config=pcfg)
            self.pre, self.post = make_pre_post_processors(
                pcfg, pretrained_path=str(path), preprocessor_overrides={"device_processor": {"device": config.device}})
        except AgentError:
            raise
        except Exception as err:  # noqa: BLE001 - a broken checkpoint is a one-line error
            raise AgentError(f"{path}: cannot load the LeRobot checkpoint: {type(err).__name__}: {err}".splitlines()[0]) from None
        self.policy.eval()
        self.policy_type = pcfg.type
        # ACT predicting afresh every tick (one action step, no temporal ensembling): its model is called
        # directly, the numbers of select_action without its two eval() calls a tick (a walk over every
        # module: a fifth of the tick on the CPU), as a frozen TorchScript trace (``traced_first_action``)
        self._act_direct = (pcfg.type == "act" and pcfg.n_action_steps == 1 and pcfg.temporal_ensemble_coeff is None
                            and not pcfg.image_features)
        self._first_action = None
        self._torch = torch

    def check_task(self, task: str) -> None:
        """Refuse a checkpoint trained on another task's layout (kpam2-train's note names its features)."""
        from kpam2_data.tasks import task_spec

        if self.note is None:
            return  # a stock lerobot-train checkpoint: its dataset says nothing here; shapes are checked by torch
        features = self.note.get("features") or {}
        spec = task_spec(task)
        action = learned_action_names(spec.action_names, self.features.config)[:len(spec.action_names)]
        want = {"observation.state": list(spec.pose_names), "action": list(action)}
        for key, names in want.items():
            if key in features and list(features[key])[:len(names)] != names:
                raise AgentError(f"{self.path}: trained on another task's layout ({key} has {len(features[key])} "
                                 f"values, task '{task}' has {len(names)})")

    def reset(self, obs: KeypointObservation) -> None:
        self.policy.reset()
        self.pre.reset()
        self.post.reset()
        self.features.reset()
        self.phase = None  # the phase the policy predicted last (a learned mode's memory)

    def observation_frame(self, obs: KeypointObservation) -> dict[str, np.ndarray]:
        """The observation as the dataset laid it out (call once per tick: it keeps the history)."""
        state, env = self.features.step(obs.t, obs.pose_vector(), obs.wrench, self.phase)
        return {"observation.state": state, "observation.environment_state": env}

    def act(self, obs: KeypointObservation) -> AgentOutput:
        return self.act_on(self.observation_frame(obs))

    def act_on(self, frame: dict[str, np.ndarray]) -> AgentOutput:
        """The policy's output for this tick's frame (``observation_frame``)."""
        from lerobot.policies.utils import prepare_observation_for_inference

        with self._torch.inference_mode():
            batch = prepare_observation_for_inference(frame, self._torch.device(self.config.device))
            action = self.post(self.select_action(self.pre(batch)))
        action = action.squeeze(0).cpu().numpy().astype(float)
        modes = self.features.config.phases
        if modes:  # the trailing dimensions predict the expert's phase: the policy's own mode from now on
            self.phase = predicted_phase(self.features.config, action[len(action) - len(modes):])
            action = action[:len(action) - len(modes)]
        k = self.features.config.admittance
        if k:  # a force target: the twist of its admittance law on the force filtered up to this tick
            action[:3] = twist_of_force_targets(action[:3], self.features.force, k)
        release = self.release_index is not None and bool(action[self.release_index] > self.config.release_threshold)
        if self.release_index is not None:
            action = np.delete(action, self.release_index)
        c = self.config
        for part, limit in ((slice(0, 3), c.max_speed), (slice(3, 6), c.max_angular_speed), (slice(6, 9), c.max_force)):
            n = np.linalg.norm(action[part])
            if n > limit:
                action[part] *= limit / n
        # A wrench-action task's dataset holds the twist, then the wrench (kpam2_data.tasks action_names).
        phase = f"{self.policy_type}:{self.phase}" if self.phase else self.policy_type
        return AgentOutput(action[:6], phase, done=release, wrench=action[6:12] if len(action) >= 12 else None)

    def select_action(self, batch: dict):
        """The policy's action for a preprocessed batch (``self.pre``), as LeRobot's ``select_action``."""
        if self._act_direct:
            if self._first_action is None:
                self._first_action = traced_first_action(self.policy.model, batch)
            return self._first_action(batch)
        return self.policy.select_action(batch)

    def config_dict(self) -> dict:
        d = {"checkpoint": str(self.path), "policy_type": self.policy_type, "rate_hz": self.rate_hz,
             "features": self.features.config.as_dict(), **asdict(self.config)}
        offline = (self.note or {}).get("offline_eval")
        if offline:  # the checkpoint's action error on held-out expert episodes (kpam2-train --eval)
            d["offline_eval"] = offline
        return d


def traced_first_action(model, batch: dict):
    """``batch -> model(batch)[0][:, 0]`` (the first action of ACT's chunk) through a frozen TorchScript trace
    of the model: the same kernels on the same numbers, without the Python of every module call (1.4-1.7x
    less time a tick on one CPU thread). The trace is of the eval path, observation tensors only (no images:
    ``_act_direct``); the agent's tests compare it with LeRobot's ``select_action`` bit for bit."""
    import torch

    keys = tuple(k for k in ("observation.state", "observation.environment_state") if k in batch)

    class FirstAction(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self, *tensors):
            return self.model(dict(zip(keys, tensors)))[0][:, 0]

    eager = FirstAction().eval()
    try:
        with torch.no_grad(), warnings.catch_warnings():
            # ACT lists its positional embeddings (a TracerWarning); torch 2.11 calls TorchScript deprecated in
            # favour of torch.compile, which on the CPU compiles for tens of seconds and fuses (other bits)
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            traced = torch.jit.freeze(torch.jit.trace(eager, tuple(torch.zeros_like(batch[k]) for k in keys),
                                                      check_trace=False))
    except Exception:  # noqa: BLE001 - a torch without TorchScript: the same numbers, eagerly
        traced = eager
    return lambda b: traced(*(b[k] for k in keys))


def _set_temporal_ensemble(pcfg, coeff: float | None) -> None:
    """The ``temporal_ensemble`` option on the checkpoint's config, before the policy is built from it."""
    if coeff is None:
        return
    if isinstance(coeff, bool) or not isinstance(coeff, (int, float)):
        raise AgentError(f"temporal_ensemble must be a number (ACT's paper: 0.01), not {coeff!r}")
    if pcfg.type != "act":
        raise AgentError(f"temporal_ensemble is ACT's; this checkpoint is {pcfg.type}")
    if pcfg.n_action_steps != 1:
        raise AgentError(f"temporal_ensemble needs an ACT that acts one step a chunk (n_action_steps 1, "
                         f"this one {pcfg.n_action_steps})")
    pcfg.temporal_ensemble_coeff = float(coeff)


@register_agent("lerobot", LeRobotAgentConfig)
def _make(config: LeRobotAgentConfig, spec: str) -> LeRobotAgent:
    path = spec.split(":", 1)[1] if ":" in spec else ""
    if not path:
        raise AgentError("agent 'lerobot' needs a checkpoint: --agent lerobot:RUN_DIR/checkpoints/last/pretrained_model")
    p = Path(path).expanduser()
    if not p.is_dir():
        raise AgentError(f"lerobot checkpoint {path}: no such folder")
    return LeRobotAgent(config, p)
