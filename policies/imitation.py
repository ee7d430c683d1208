"""``kpam2-train``: train a LeRobot policy (ACT or Diffusion) on an exported kpam2 dataset.

    kpam2-train datasets/kpam2_pegs --policy act --steps 3000 --out runs/train_act

LeRobot's own pieces do the work: its policy classes (``make_policy``), its pre/post-processors
(``make_pre_post_processors``, every input group normalized, the environment state included), its
optimizer and scheduler presets and its checkpoint layout (``save_checkpoint``):
``RUN_DIR/checkpoints/NNNNNN/pretrained_model/`` with ``checkpoints/last`` pointing at the newest, a
folder that ``PolicyClass.from_pretrained`` and ``kpam2-record --agent lerobot:PATH`` load.

The one thing done differently from ``lerobot-train`` is the data path (``policies.windows``): the
dataset's frames are read once into memory and the windows that the policy's ``delta_indices`` ask for
are gathered with numpy, with the same clamping and ``*_is_pad`` masks at episode ends as
``LeRobotDataset`` (per item through the dataset that cost ~4 ms, which made loading, not the model, the
bottleneck on a CPU).

``--resume RUN --steps N`` carries a run on from its last checkpoint to N steps in all, as
``lerobot-train --resume`` does: LeRobot's checkpoint reader restores the optimizer, scheduler and random
state, the processors are the checkpoint's, and the frames of each batch come one batch at a time from
the run's seed, so the resumed run trains on the batches an uninterrupted one would.

``--decay-steps D`` lowers the learning rate along a half cosine to 0 over the run's last D steps (constant
before them: a warmup-stable-decay schedule without the warmup); it is the one setting a resumed run may
add, so a run trained at a constant rate can be carried on into its decay.

It runs unchanged under ``accelerate launch`` (LeRobot's own way to train on several GPUs or
machines; ``--multi_gpu --num_processes 2`` with ``--device cpu`` on one machine's CPUs, as
``accelerate launch --cpu`` starts one process without MPI): accelerate's ``Accelerator`` prepares the model,
optimizer, scheduler and the window loader as ``lerobot-train`` does (each process gets its own batches
and the gradients are averaged, so the effective batch is ``--batch-size`` x processes), and only the
main process writes the checkpoints and ``kpam2_agent.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from kpam2_data.imitation_features import read_feature_config
from kpam2_data.lerobot_env import offline_quiet_lerobot
from kpam2_data.options import parse_key_value
from policies.dataset import DatasetError, load_columns
from policies.windows import WindowSampler, keyframe_weights, sampling_weights, transition_weights, window_loader

EXIT_USAGE = 2
POLICIES = ("act", "diffusion")

# Sizes for a state-only, 24-dimensional input trained on a CPU in minutes; any field can be
# overridden with --option KEY=VALUE. Absolute ACT (no VAE) learned a feedback law best in our tests.
DEFAULT_OPTIONS = {
    "act": {"chunk_size": 10, "n_action_steps": 1, "use_vae": False, "dropout": 0.0, "dim_model": 256,
            "n_heads": 4, "dim_feedforward": 1024, "n_encoder_layers": 2, "n_decoder_layers": 1,
            "optimizer_lr": 1e-4},
    "diffusion": {"n_obs_steps": 2, "horizon": 16, "n_action_steps": 8, "down_dims": (64, 128, 256),
                  "noise_scheduler_type": "DDIM", "num_inference_steps": 10, "scheduler_warmup_steps": 100},
}


class TrainError(Exception):
    pass


# The smallest standard deviation each kind of dimension is normalized by, in its SI unit: a dimension that
# barely moves in the data (the perceived hole top, a rotation column near 1) would otherwise be divided by
# ~1e-8 and its float noise blown up to order one.
STD_FLOORS = (("phase.", 0.1), ("phase_now.", 0.1), ("phase_count.", 0.5), ("phase_time", 0.5), ("dp.", 1e-4),
              ("wrench_cmd.f", 0.5), ("force_target.", 0.5), ("wrench_cmd.t", 0.02), ("wrench.f", 0.5), ("wrench.t", 0.02),
              ("twist.v", 1e-3), ("twist.w", 0.01), ("elapsed", 1.0), ("contact.on", 0.1), ("contact.count", 0.5),
              ("contact.time", 0.5), ("contact.dp.", 1e-3), ("contact", 1e-3), ("fine.", 0.1))
ROTATION_FLOOR, POSITION_FLOOR = 0.01, 1e-3


def std_floor(name: str) -> float:
    """The floor for a named dimension (``kpam2_data`` names: ``p_peg_end.x``, ``p_peg_end.r01``, ``wrench.fx@-0.1s``)."""
    for prefix, floor in STD_FLOORS:
        if name.startswith(prefix):
            return floor
    return ROTATION_FLOOR if name.rsplit(".", 1)[-1].startswith("r") else POSITION_FLOOR


def floored_stats(stats: dict, features: dict) -> dict:
    """The dataset's stats with every float vector's std raised to its dimension's floor."""
    out = {}
    for key, s in stats.items():
        names = (features.get(key) or {}).get("names")
        if not isinstance(s, dict) or "std" not in s or not names or len(names) != len(np.ravel(s["std"])):
            out[key] = s
            continue
        floor = np.array([std_floor(n) for n in names], dtype=np.asarray(s["std"]).dtype)
        out[key] = {**s, "std": np.maximum(np.asarray(s["std"]), floor)}
    return out


def policy_config(policy_type: str, device: str, options: dict):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.configs.types import NormalizationMode
    from lerobot.policies.factory import make_policy_config

    if policy_type not in POLICIES:
        raise TrainError(f"unknown policy '{policy_type}' (known: {', '.join(POLICIES)})")
    kwargs = {**DEFAULT_OPTIONS[policy_type], **options}
    known = {f.name for f in fields(PreTrainedConfig.get_choice_class(policy_type))}
    unknown = sorted(set(kwargs) - known)
    if unknown:
        raise TrainError(f"policy '{policy_type}' has no option(s) {', '.join(unknown)}")
    cfg = make_policy_config(policy_type, device=device, push_to_hub=False, **kwargs)
    # LeRobot's default mapping leaves the environment state un-normalized; the wrench is in N and
    # N m next to metre-scale poses, so it gets the same treatment as the state.
    cfg.normalization_mapping = {**cfg.normalization_mapping, "ENV": NormalizationMode.MEAN_STD}
    return cfg


def make_accelerator(device: str):
    """``lerobot-train``'s Accelerator: one process, or one of many under ``accelerate launch``; the
    scheduler steps once per optimizer step whatever the number of processes."""
    import torch
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs

    # Without a GPU, Accelerator(cpu=False) does not join a multi-process launch: each process would
    # train alone and write the checkpoints. cpu=True makes it one process of a MULTI_CPU group.
    cpu = device == "cpu" or (device == "auto" and not torch.cuda.is_available())
    ddp = DistributedDataParallelKwargs(find_unused_parameters=True)
    return Accelerator(step_scheduler_with_optimizer=False, kwargs_handlers=[ddp], cpu=cpu)


def run_device(requested: str, accelerator) -> str:
    """The policy's device: the accelerator's (``auto``: a GPU where there is one, unless launched with --cpu)."""
    kind = accelerator.device.type
    if requested not in ("auto", kind):
        raise TrainError(f"--device {requested}: this process runs on {kind}"
                         f"{' (no CUDA device here)' if requested == 'cuda' else ''}")
    return kind


def optimizer_step(policy, preprocessor, optimizer, batch: dict, grad_clip: float, accelerator=None) -> float:
    """One step on a batch: forward through the preprocessor, backward, clip, update. Returns the loss
    (with an accelerator, its mean over the processes, so that all of them stop on a non-finite one)."""
    import torch

    loss, _ = policy.forward(preprocessor(batch))
    if accelerator is None:
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), grad_clip)
    else:
        accelerator.backward(loss)
        accelerator.clip_grad_norm_(policy.parameters(), grad_clip)
    optimizer.step()
    optimizer.zero_grad()
    if accelerator is None:
        return loss.item()
    return accelerator.reduce(loss.detach(), reduction="mean").item()


@dataclass(frozen=True)
class Resume:
    """What ``--resume RUN`` continues: the run's newest checkpoint and what it was trained with."""
    checkpoint: Path
    step: int
    policy_type: str
    seed: int
    batch_size: int
    transition_weight: float
    keyframe_weight: float
    features: dict
    resumed_at: tuple[int, ...]


def read_resume(run: Path) -> Resume:
    """The last checkpoint of a ``kpam2-train`` run folder, as ``lerobot-train --resume`` reads one."""
    from policies.agents.lerobot_agent import AGENT_INFO, checkpoint_note

    last = run / "checkpoints" / "last"
    model, state = last / "pretrained_model", last / "training_state"
    if not (model / AGENT_INFO).is_file() or not (state / "training_step.json").is_file():
        raise TrainError(f"--resume {run}: not a kpam2-train run (needs checkpoints/last with {AGENT_INFO} "
                         "and its training_state)")
    try:
        cfg = json.loads((model / "train_config.json").read_text())
        note = checkpoint_note(model)
        step = int(json.loads((state / "training_step.json").read_text())["step"])
        return Resume(last.resolve(), step, cfg["policy"]["type"], int(cfg["seed"]), int(cfg["batch_size"]),
                      float(note["transition_weight"]), float(note["keyframe_weight"]), note["features"],
                      tuple(note.get("resumed_at", ())))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TrainError(f"--resume {run}: cannot read its last checkpoint: {type(err).__name__}: {err}") from None


@contextlib.contextmanager
def _reading(resume: Resume | None):
    """A damaged resumed checkpoint (weights, processors, optimizer or random state) is one line."""
    try:
        yield
    except Exception as err:  # noqa: BLE001 - whatever LeRobot, torch or safetensors raise on a broken file
        if resume is None or isinstance(err, TrainError):
            raise
        raise TrainError(f"--resume: cannot load {resume.checkpoint}: {type(err).__name__}: {err}".splitlines()[0]) from None


def _policy_parts(pcfg, meta, stats: dict, device: str, resume: Resume | None):
    """The policy and its processors: new ones, or the resumed checkpoint's weights and processors (their
    normalization stats are the checkpoint's, as on LeRobot's resume)."""
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    policy = make_policy(pcfg, ds_meta=meta)
    if resume is None:
        return (policy, *make_pre_post_processors(pcfg, dataset_stats=stats))
    from safetensors.torch import load_model

    model = resume.checkpoint / "pretrained_model"
    load_model(policy, model / "model.safetensors", strict=True, device=device)
    return (policy, *make_pre_post_processors(pcfg, pretrained_path=str(model),
                                              preprocessor_overrides={"device_processor": {"device": device}}))


def _run_policy_config(dataset_dir: Path, policy_type: str, device: str, options: dict | None, features: dict,
                       resume: Resume | None):
    """A new run's policy config, or the resumed run's (the dataset must have the features it was trained on)."""
    if resume is None:
        return policy_config(policy_type, device, options or {})
    from lerobot.configs.policies import PreTrainedConfig

    if features != resume.features:
        raise TrainError(f"{dataset_dir}: not the features the resumed run was trained on")
    with _reading(resume):
        pcfg = PreTrainedConfig.from_pretrained(resume.checkpoint / "pretrained_model")
    pcfg.device = device
    return pcfg


def _train_config(dataset_dir: Path, pcfg, out: Path, seed: int, steps: int, batch_size: int, save_every: int):
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id=f"local/{dataset_dir.name}", root=str(dataset_dir)),
                              policy=pcfg, output_dir=out, job_name=f"kpam2_{pcfg.type}", seed=seed, steps=steps,
                              batch_size=batch_size, num_workers=0, save_freq=save_every or steps)
    cfg.wandb.enable = False
    cfg.optimizer = pcfg.get_optimizer_preset()
    cfg.scheduler = pcfg.get_scheduler_preset()
    return cfg


def train(dataset_dir: Path, policy_type: str, steps: int, out: Path, batch_size: int = 64, seed: int = 0,
          device: str = "cpu", options: dict | None = None, save_every: int = 0, progress: bool = True,
          accelerator=None, transition_weight: float = 1.0, keyframe_weight: float = 1.0,
          resume: Resume | None = None, decay_steps: int = 0) -> Path:
    """Train to ``steps`` optimizer steps, the last ``decay_steps`` of them at a decayed rate (``lr_factor``);
    with ``resume`` (its policy, seed, batch size and weights are the run's) carry on from the checkpoint's
    step: the same optimizer state, random state and batches as an uninterrupted run. Returns the last
    checkpoint's ``pretrained_model`` folder."""
    offline_quiet_lerobot()
    import torch
    from lerobot.common.train_utils import load_training_state
    from lerobot.optim.factory import make_optimizer_and_scheduler

    accelerator = accelerator or make_accelerator(device)
    device = run_device(device, accelerator)
    accelerator.wait_for_everyone()  # every process has checked its arguments before any writes
    torch.manual_seed(seed)
    meta, columns, episode_index = load_columns(dataset_dir, f"local/{dataset_dir.name}")
    features = {k: meta.features[k]["names"] for k in columns}
    pcfg = _run_policy_config(dataset_dir, policy_type, device, options, features, resume)
    cfg = _train_config(dataset_dir, pcfg, out, seed, steps, batch_size, save_every)
    if decay_steps and cfg.scheduler is not None:
        raise TrainError(f"--decay-steps: {pcfg.type} trains with LeRobot's own schedule ({cfg.scheduler.type})")
    stats = floored_stats(meta.stats, meta.features)
    with _reading(resume):
        policy, preprocessor, postprocessor = _policy_parts(pcfg, meta, stats, device, resume)
        optimizer, scheduler = make_optimizer_and_scheduler(cfg, policy)
        base_lrs = [group["lr"] for group in optimizer.param_groups]  # the preset's, whatever a checkpoint holds
        start = 0
        if resume is not None:  # LeRobot's own reader: step, optimizer, scheduler and the random state
            start, optimizer, scheduler = load_training_state(resume.checkpoint, optimizer, scheduler)
    sampler = WindowSampler(columns, episode_index, {
        **{k: pcfg.observation_delta_indices for k in columns if k.startswith("observation.")},
        "action": pcfg.action_delta_indices}, seed)
    action_names = meta.features["action"]["names"]
    action_std = np.asarray(stats["action"]["std"], dtype=float)
    weights = sampling_weights(
        transition_weights(columns["action"], action_names, episode_index, transition_weight),
        keyframe_weights(columns["action"], action_names, episode_index, action_std, keyframe_weight))
    n = accelerator.num_processes
    loader = window_loader(sampler, batch_size, steps * n, seed, weights, skip=start * n)
    policy, optimizer, loader = accelerator.prepare(policy, optimizer, loader)
    if scheduler is not None:
        scheduler = accelerator.prepare(scheduler)
    note = {"fps": meta.fps, "dataset": str(dataset_dir.resolve()), "policy": pcfg.type, "steps": steps,
            "features": features, "feature_config": read_feature_config(dataset_dir).as_dict(),
            "transition_weight": transition_weight, "keyframe_weight": keyframe_weight,
            **({"resumed_at": [*resume.resumed_at, start]} if resume is not None else {}),
            **({"decay_steps": decay_steps} if decay_steps else {})}
    run = _Run(cfg, accelerator, policy, optimizer, scheduler, preprocessor, postprocessor, note, base_lrs)
    last_dir = run.loop(loader, start, save_every, progress and accelerator.is_main_process)
    accelerator.wait_for_everyone()
    accelerator.end_training()
    return last_dir / "pretrained_model"


class _Run:
    """The training loop's parts, prepared by the accelerator; ``note`` is kpam2-train's note
    (``kpam2_agent.json``) written into every checkpoint; ``base_lrs``: the optimizer preset's rate of each
    parameter group, which ``--decay-steps`` scales."""

    def __init__(self, cfg, accelerator, policy, optimizer, scheduler, preprocessor, postprocessor, note: dict,
                 base_lrs: list[float]):
        self.cfg, self.accelerator, self.note, self.base_lrs = cfg, accelerator, note, base_lrs
        self.policy, self.optimizer, self.scheduler = policy, optimizer, scheduler
        self.preprocessor, self.postprocessor = preprocessor, postprocessor

    def loop(self, loader, start: int, save_every: int, progress: bool) -> Path:
        """Every batch of ``loader`` is one step after ``start``; returns the last checkpoint's folder."""
        from tqdm import tqdm

        steps, grad_clip = self.cfg.steps, self.cfg.optimizer.grad_clip_norm
        self.policy.train()
        bar = tqdm(total=steps, initial=start, desc=f"train {self.cfg.policy.type}", unit="step", disable=not progress)
        last_dir = None
        decay = self.note.get("decay_steps", 0)
        for step, batch in enumerate(loader, start=start + 1):
            # Without a LeRobot schedule each step's rate is set here, from this run's --decay-steps: a run
            # resumed after a decay trains at the preset's rate again, not at the decayed one its checkpoint holds.
            if self.scheduler is None:
                for group, lr in zip(self.optimizer.param_groups, self.base_lrs):
                    group["lr"] = lr * lr_factor(step, steps, decay)
            loss = optimizer_step(self.policy, self.preprocessor, self.optimizer, batch, grad_clip, self.accelerator)
            if not math.isfinite(loss):
                raise TrainError(f"loss became {loss} at step {step}")
            if self.scheduler is not None:
                self.scheduler.step()
            bar.update(1)
            if step % 10 == 0 or step == steps:
                bar.set_postfix(loss=f"{loss:.4f}")
            if step == steps or (save_every and step % save_every == 0):
                last_dir = self.save(step)
        bar.close()
        return last_dir

    def save(self, step: int) -> Path:
        """LeRobot's checkpoint of this step and kpam2-train's note, written by the main process only."""
        from lerobot.common.train_utils import get_step_checkpoint_dir, save_checkpoint, update_last_checkpoint
        from policies.agents.lerobot_agent import AGENT_INFO

        acc = self.accelerator
        folder = get_step_checkpoint_dir(self.cfg.output_dir, self.cfg.steps, step)
        if acc.is_main_process:
            save_checkpoint(folder, step, self.cfg, acc.unwrap_model(self.policy), self.optimizer, self.scheduler,
                            self.preprocessor, self.postprocessor, num_processes=acc.num_processes,
                            batch_size=self.cfg.batch_size)
            (folder / "pretrained_model" / AGENT_INFO).write_text(json.dumps(self.note, indent=2))
            update_last_checkpoint(folder)
        acc.wait_for_everyone()
        return folder


def lr_factor(step: int, steps: int, decay: int) -> float:
    """The learning rate of optimizer step ``step`` (1 to ``steps``) over the policy's: 1, then a half cosine
    from 1 towards 0 over the last ``decay`` steps."""
    k = step - 1 - (steps - decay)
    return 1.0 if k < 0 else 0.5 * (1.0 + math.cos(math.pi * (k / decay)))


def _parse_option(text: str):
    try:
        key, value = parse_key_value(text, "--option")
    except ValueError as err:
        raise TrainError(str(err)) from None
    return key, tuple(value) if isinstance(value, list) else value  # LeRobot's configs hold tuples


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kpam2-train", description="Train a LeRobot policy on an exported kpam2 dataset.")
    p.add_argument("dataset", help="dataset folder written by kpam2-export")
    p.add_argument("--policy", default=None, help="act or diffusion (default act)")
    p.add_argument("--steps", type=int, default=3000, help="optimizer steps in all (default 3000)")
    p.add_argument("--out", default=None, help="run folder to create (must not exist)")
    p.add_argument("--resume", default=None, metavar="RUN",
                   help="carry on a run folder of kpam2-train from its last checkpoint to --steps in all, with the "
                        "run's policy, options, batch size, seed and weights (the same batches and optimizer state "
                        "as an uninterrupted run)")
    p.add_argument("--batch-size", type=int, default=None, help="default 64")
    p.add_argument("--seed", type=int, default=None, help="default 0")
    p.add_argument("--device", default="auto", help="auto (cuda where there is one), cpu or cuda")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="set a field of the policy config, e.g. chunk_size=20 (repeatable)")
    p.add_argument("--save-every", type=int, default=0, help="also checkpoint every N steps")
    p.add_argument("--eval", default=None, metavar="DATASET",
                   help="after training, the action error on this dataset's episodes (held-out expert trials, exported "
                        "with the same features), teacher-forced; written beside the checkpoint and into the trial "
                        "metadata of the learned agent")
    p.add_argument("--transition-weight", type=float, default=None, metavar="W",
                   help="a learned mode's dataset (kpam2-export --phases): draw the frames around each change of "
                        "phase W times as often (default 1: uniform)")
    p.add_argument("--keyframe-weight", type=float, default=None, metavar="W",
                   help="draw the frames around the expert's largest action changes (its decisions: a slide "
                        "stopped on a dip) W times as often (default 1: uniform)")
    p.add_argument("--decay-steps", type=int, default=0, metavar="D",
                   help="lower the learning rate along a half cosine to 0 over the last D of --steps (default 0: "
                        "constant, ACT's preset); a resumed run may add it")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch's CPU threads (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _main_process() -> bool:
    """Before the accelerator exists: rank 0 of an ``accelerate launch``, or a lone process."""
    return os.environ.get("RANK", "0") == "0"


RUN_SETTINGS = {"policy": "act", "batch_size": 64, "seed": 0, "transition_weight": 1.0, "keyframe_weight": 1.0}


def _run_settings(args) -> tuple[Path, Resume | None]:
    """The run folder and, with --resume, what it continues; fills the settings a run fixes (policy,
    batch size, seed, weights) with their defaults or the resumed run's."""
    if args.resume is None:
        if args.out is None:
            raise TrainError("--out is required (or --resume RUN)")
        out = Path(args.out)
        if out.exists():
            raise TrainError(f"{out} already exists: choose a new --out, or --resume it")
        for key, default in RUN_SETTINGS.items():
            if getattr(args, key) is None:
                setattr(args, key, default)
        return out, None
    run = Path(args.resume)
    given = [f"--{k.replace('_', '-')}" for k in RUN_SETTINGS if getattr(args, k) is not None]
    if args.option:
        given.append("--option")
    if given:
        raise TrainError(f"--resume carries on the run with its own settings: drop {', '.join(given)}")
    if args.out is not None and Path(args.out).resolve() != run.resolve():
        raise TrainError("--resume writes into the run folder itself: drop --out")
    resume = read_resume(run)
    if args.steps <= resume.step:
        raise TrainError(f"--steps {args.steps}: {run} is already at step {resume.step} (--steps counts them all)")
    args.policy, args.batch_size, args.seed = resume.policy_type, resume.batch_size, resume.seed
    args.transition_weight, args.keyframe_weight = resume.transition_weight, resume.keyframe_weight
    return run, resume


def _check_args(args) -> None:
    if args.threads is not None and args.threads < 1:
        raise TrainError("--threads must be at least 1")
    if not (Path(args.dataset) / "meta" / "info.json").is_file():
        raise TrainError(f"{args.dataset}: not a LeRobot dataset (no meta/info.json)")
    if args.steps < 1 or (args.batch_size is not None and args.batch_size < 1):
        raise TrainError("--steps and --batch-size must be at least 1")
    if not 0 <= args.decay_steps <= args.steps:
        raise TrainError(f"--decay-steps {args.decay_steps}: must be between 0 and --steps ({args.steps})")
    for flag, value in (("--transition-weight", args.transition_weight), ("--keyframe-weight", args.keyframe_weight)):
        if value is not None and (not math.isfinite(value) or value <= 0):
            raise TrainError(f"{flag} must be a positive number")
    if args.device not in ("auto", "cpu", "cuda"):
        raise TrainError(f"--device {args.device}: expected auto, cpu or cuda")
    if args.eval and not (Path(args.eval) / "meta" / "info.json").is_file():
        raise TrainError(f"--eval {args.eval}: not a LeRobot dataset (no meta/info.json)")


def main(argv: list[str] | None = None) -> int:
    offline_quiet_lerobot()
    # torch's OpenMP workers spin while they wait for work: beside another busy process on few cores they
    # spin against each other and a step takes many times longer. Waiting passively costs nothing alone. It
    # is read when an OpenMP runtime loads, so before anything imports torch or the agents (small_gicp).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    args = _parser().parse_args(argv)
    try:
        _check_args(args)
        out, resume = _run_settings(args)
        if args.threads is not None:
            import torch

            torch.set_num_threads(args.threads)
        options = dict(_parse_option(o) for o in args.option)
        accelerator = make_accelerator(args.device)
        model_dir = train(Path(args.dataset), args.policy, args.steps, out, args.batch_size, args.seed, args.device,
                          options, args.save_every, progress=not args.quiet, accelerator=accelerator,
                          transition_weight=args.transition_weight, keyframe_weight=args.keyframe_weight,
                          resume=resume, decay_steps=args.decay_steps)
    except (TrainError, DatasetError) as err:
        if _main_process():
            print(f"kpam2-train: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("kpam2-train: interrupted", file=sys.stderr)
        return 130
    if accelerator.is_main_process and args.eval:
        from policies.offline_eval import EvalError, offline_action_error, write_offline_eval

        try:
            result = offline_action_error(model_dir, Path(args.eval))
        except EvalError as err:
            print(f"kpam2-train: error: {err}", file=sys.stderr)
            return EXIT_USAGE
        write_offline_eval(model_dir, result)
        print(f"kpam2-train: offline action error on {result['episodes']} episode(s) of {args.eval}: linear "
              f"{result['linear_error_mm_s_median']:.1f} mm/s median, {result['linear_error_mm_s_mean']:.1f} mean "
              f"(labels {result['label_speed_mm_s_mean']:.1f} mm/s), cosine {result['linear_cosine_mean']:.2f}")
    if accelerator.is_main_process:
        n = accelerator.num_processes
        carried = f" (resumed at step {resume.step})" if resume is not None else ""
        print(f"kpam2-train: {args.policy} trained {args.steps} steps{carried} on {accelerator.device.type}"
              f"{f' in {n} processes (batch {args.batch_size} each)' if n > 1 else ''} -> {model_dir}")
        print(f"  evaluate: kpam2-record --agent lerobot:{model_dir} ...")
    return 0


if __name__ == "__main__":
    sys.exit(main())
