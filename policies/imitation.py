"""``kpam2-train``: train a LeRobot policy (ACT or Diffusion) on an exported kpam2 dataset.

    kpam2-train datasets/kpam2_pegs --policy act --steps 3000 --out runs/train_act

LeRobot's own pieces do the work: its policy classes (``make_policy``), its pre/post-processors
(``make_pre_post_processors``, every input group normalized, the environment state included), its
optimizer and scheduler presets and its checkpoint layout (``save_checkpoint``):
``RUN_DIR/checkpoints/NNNNNN/pretrained_model/`` with ``checkpoints/last`` pointing at the newest, a
folder that ``PolicyClass.from_pretrained`` and ``kpam2-record --agent lerobot:PATH`` load.

The one thing done differently from ``lerobot-train`` is the data path: the dataset's frames are read
once into memory and the windows that the policy's ``delta_indices`` ask for are gathered with numpy,
with the same clamping and ``*_is_pad`` masks at episode ends as ``LeRobotDataset`` (per item through
the dataset that cost ~4 ms, which made loading, not the model, the bottleneck on a CPU).

It runs unchanged under ``accelerate launch`` (LeRobot's own way to train on several GPUs or
machines; ``--multi_gpu --num_processes 2`` with ``--device cpu`` on one machine's CPUs, as
``accelerate launch --cpu`` starts one process without MPI): accelerate's ``Accelerator`` prepares the model,
optimizer, scheduler and the window loader as ``lerobot-train`` does (each process gets its own batches
and the gradients are averaged, so the effective batch is ``--batch-size`` x processes), and only the
main process writes the checkpoints and ``kpam2_agent.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np

from kpam2_data.imitation_features import read_feature_config
from kpam2_data.lerobot_env import offline_quiet_lerobot
from kpam2_data.options import parse_key_value
from policies.dataset import DatasetError, load_columns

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
KEYFRAME_QUANTILE = 0.95  # --keyframe-weight: the frames whose action changed more than this share of the others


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


class WindowSampler:
    """Random training windows from a dataset held in memory as numpy arrays."""

    def __init__(self, columns: dict[str, np.ndarray], episode_index: np.ndarray,
                 delta_indices: dict[str, list[int] | None], seed: int):
        self.columns = columns
        self.delta = {k: (np.asarray(v) if v is not None else None) for k, v in delta_indices.items()}
        starts = np.r_[0, np.flatnonzero(np.diff(episode_index)) + 1]
        ends = np.r_[starts[1:], len(episode_index)]
        counts = ends - starts
        self.ep_start = np.repeat(starts, counts)
        self.ep_end = np.repeat(ends, counts)  # exclusive
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.ep_start)

    def batch(self, size: int) -> dict[str, np.ndarray]:
        return self.windows(self.rng.integers(0, len(self), size))

    def windows(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The windows around frames ``idx``, one row each."""
        out = {}
        for key, values in self.columns.items():
            d = self.delta.get(key)
            if d is None:
                out[key] = values[idx]
                continue
            query = idx[:, None] + d[None, :]
            lo, hi = self.ep_start[idx][:, None], self.ep_end[idx][:, None] - 1
            out[key] = values[np.clip(query, lo, hi)]
            out[f"{key}_is_pad"] = (query < lo) | (query > hi)
        return out


class _Windows:
    """A map-style dataset of windows, fetched a whole batch at a time (``__getitems__``)."""

    def __init__(self, sampler: WindowSampler):
        self.sampler = sampler

    def __len__(self) -> int:
        return len(self.sampler)

    def __getitems__(self, idx: list[int]) -> dict[str, np.ndarray]:
        return self.sampler.windows(np.asarray(idx))


def _as_tensors(batch: dict[str, np.ndarray]) -> dict:
    import torch

    return {k: torch.from_numpy(v) for k, v in batch.items()}


def transition_weights(action: np.ndarray, action_names: list[str], episode_index: np.ndarray,
                       weight: float, span: int = 5) -> np.ndarray | None:
    """Per-frame sampling weights of a learned mode's dataset: ``weight`` for the ``span`` frames before and
    after each change of the labelled phase (``phase.*`` action dimensions), 1 elsewhere. A phase ends on a
    single frame (the touch's force passing its threshold), so in uniform batches the policy hardly ever
    sees the frames that teach it to switch. None where the dataset has no phase dimensions."""
    cols = [i for i, n in enumerate(action_names) if n.startswith("phase.")]
    if not cols or weight == 1.0:
        return None
    label = np.argmax(action[:, cols], axis=1)
    change = np.flatnonzero((np.diff(label) != 0) & (np.diff(episode_index) == 0)) + 1
    return np.where(_near(change, episode_index, span), weight, 1.0)


def keyframe_weights(action: np.ndarray, action_names: list[str], episode_index: np.ndarray, std: np.ndarray,
                     weight: float, quantile: float = KEYFRAME_QUANTILE, span: int = 5) -> np.ndarray | None:
    """Per-frame sampling weights that focus on the expert's decisions (keyframes, Wen et al. 2021): ``weight``
    for the ``span`` frames around each frame whose action changed most from the frame before (the top
    ``1 - quantile`` of the change, each dimension in units of its floored std; phase dimensions left out),
    1 elsewhere. A policy that sees its own recent motion predicts most frames by carrying that motion on;
    the frames where the expert stops or turns (a slide halted on a 0.1 mm dip) are the few it cannot, and
    in uniform batches it hardly sees them. None for ``weight`` 1."""
    if weight == 1.0:
        return None
    cols = [i for i, n in enumerate(action_names) if not n.startswith("phase.")]
    a = action[:, cols] / std[cols]
    same = np.diff(episode_index) == 0
    change = np.zeros(len(a))
    change[1:][same] = np.linalg.norm(np.diff(a, axis=0), axis=1)[same]
    threshold = np.quantile(change[1:][same], quantile) if same.any() else np.inf
    return np.where(_near(np.flatnonzero(change > threshold), episode_index, span), weight, 1.0)


def _near(frames: np.ndarray, episode_index: np.ndarray, span: int) -> np.ndarray:
    """The frames within ``span`` of any of ``frames`` in the same episode."""
    near = np.zeros(len(episode_index), dtype=bool)
    for k in frames:
        lo, hi = max(0, k - span), min(len(episode_index), k + span)
        near[lo:hi] |= episode_index[lo:hi] == episode_index[k]
    return near


def sampling_weights(*weights: np.ndarray | None) -> np.ndarray | None:
    """The product of the weights given (None: uniform)."""
    given = [w for w in weights if w is not None]
    return np.prod(given, axis=0) if given else None


def window_loader(sampler: WindowSampler, batch_size: int, n_batches: int, seed: int,
                  weights: np.ndarray | None = None):
    """A DataLoader of ``n_batches`` batches of windows around frames drawn at random (with replacement,
    by ``weights`` where given). ``accelerator.prepare`` shards its batches across processes, as
    ``lerobot-train``'s loader."""
    import torch
    from torch.utils.data import BatchSampler, DataLoader, RandomSampler, WeightedRandomSampler

    generator = torch.Generator().manual_seed(seed)
    if weights is None:
        frames = RandomSampler(range(len(sampler)), replacement=True, num_samples=n_batches * batch_size,
                               generator=generator)
    else:
        frames = WeightedRandomSampler(torch.as_tensor(weights, dtype=torch.double), n_batches * batch_size,
                                       replacement=True, generator=generator)
    return DataLoader(_Windows(sampler), batch_sampler=BatchSampler(frames, batch_size, drop_last=True),
                      collate_fn=_as_tensors)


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


def train(dataset_dir: Path, policy_type: str, steps: int, out: Path, batch_size: int = 64, seed: int = 0,
          device: str = "cpu", options: dict | None = None, save_every: int = 0, progress: bool = True,
          accelerator=None, transition_weight: float = 1.0, keyframe_weight: float = 1.0) -> Path:
    offline_quiet_lerobot()
    import torch
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.optim.factory import make_optimizer_and_scheduler

    accelerator = accelerator or make_accelerator(device)
    device = run_device(device, accelerator)
    accelerator.wait_for_everyone()  # every process has checked its arguments before any writes
    torch.manual_seed(seed)
    repo_id = f"local/{dataset_dir.name}"
    meta, columns, episode_index = load_columns(dataset_dir, repo_id)
    pcfg = policy_config(policy_type, device, options or {})
    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id=repo_id, root=str(dataset_dir)), policy=pcfg,
                              output_dir=out, job_name=f"kpam2_{policy_type}", seed=seed, steps=steps,
                              batch_size=batch_size, num_workers=0, save_freq=save_every or steps)
    cfg.wandb.enable = False
    cfg.optimizer = pcfg.get_optimizer_preset()
    cfg.scheduler = pcfg.get_scheduler_preset()

    policy = make_policy(pcfg, ds_meta=meta)
    stats = floored_stats(meta.stats, meta.features)
    preprocessor, postprocessor = make_pre_post_processors(pcfg, dataset_stats=stats)
    optimizer, scheduler = make_optimizer_and_scheduler(cfg, policy)
    sampler = WindowSampler(columns, episode_index, {
        **{k: pcfg.observation_delta_indices for k in columns if k.startswith("observation.")},
        "action": pcfg.action_delta_indices}, seed)
    action_names = meta.features["action"]["names"]
    action_std = np.asarray(stats["action"]["std"], dtype=float)
    weights = sampling_weights(
        transition_weights(columns["action"], action_names, episode_index, transition_weight),
        keyframe_weights(columns["action"], action_names, episode_index, action_std, keyframe_weight))
    loader = window_loader(sampler, batch_size, steps * accelerator.num_processes, seed, weights)
    policy, optimizer, loader = accelerator.prepare(policy, optimizer, loader)
    if scheduler is not None:
        scheduler = accelerator.prepare(scheduler)
    run = _Run(cfg, accelerator, policy, optimizer, scheduler, preprocessor, postprocessor)
    last_dir = run.loop(loader, save_every, progress and accelerator.is_main_process)
    model_dir = last_dir / "pretrained_model"
    if accelerator.is_main_process:
        note = {"fps": meta.fps, "dataset": str(dataset_dir.resolve()), "policy": policy_type, "steps": steps,
                "features": {k: meta.features[k]["names"] for k in columns},
                "feature_config": read_feature_config(dataset_dir).as_dict(), "transition_weight": transition_weight,
                "keyframe_weight": keyframe_weight}
        from policies.agents.lerobot_agent import AGENT_INFO

        (model_dir / AGENT_INFO).write_text(json.dumps(note, indent=2))
    accelerator.wait_for_everyone()
    accelerator.end_training()
    return model_dir


class _Run:
    """The training loop's parts, prepared by the accelerator."""

    def __init__(self, cfg, accelerator, policy, optimizer, scheduler, preprocessor, postprocessor):
        self.cfg, self.accelerator = cfg, accelerator
        self.policy, self.optimizer, self.scheduler = policy, optimizer, scheduler
        self.preprocessor, self.postprocessor = preprocessor, postprocessor

    def loop(self, loader, save_every: int, progress: bool) -> Path:
        """Every batch of ``loader`` is one step; returns the last checkpoint's folder."""
        from tqdm import tqdm

        steps, grad_clip = self.cfg.steps, self.cfg.optimizer.grad_clip_norm
        self.policy.train()
        bar = tqdm(total=steps, desc=f"train {self.cfg.policy.type}", unit="step", disable=not progress)
        last_dir = None
        for step, batch in enumerate(loader, start=1):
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
        """LeRobot's checkpoint of this step, written by the main process only."""
        from lerobot.common.train_utils import get_step_checkpoint_dir, save_checkpoint, update_last_checkpoint

        acc = self.accelerator
        folder = get_step_checkpoint_dir(self.cfg.output_dir, self.cfg.steps, step)
        if acc.is_main_process:
            save_checkpoint(folder, step, self.cfg, acc.unwrap_model(self.policy), self.optimizer, self.scheduler,
                            self.preprocessor, self.postprocessor, num_processes=acc.num_processes,
                            batch_size=self.cfg.batch_size)
            update_last_checkpoint(folder)
        acc.wait_for_everyone()
        return folder


def _parse_option(text: str):
    try:
        key, value = parse_key_value(text, "--option")
    except ValueError as err:
        raise TrainError(str(err)) from None
    return key, tuple(value) if isinstance(value, list) else value  # LeRobot's configs hold tuples


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kpam2-train", description="Train a LeRobot policy on an exported kpam2 dataset.")
    p.add_argument("dataset", help="dataset folder written by kpam2-export")
    p.add_argument("--policy", default="act", help="act or diffusion (default act)")
    p.add_argument("--steps", type=int, default=3000, help="optimizer steps (default 3000)")
    p.add_argument("--out", required=True, help="run folder to create (must not exist)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", help="auto (cuda where there is one), cpu or cuda")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="set a field of the policy config, e.g. chunk_size=20 (repeatable)")
    p.add_argument("--save-every", type=int, default=0, help="also checkpoint every N steps")
    p.add_argument("--eval", default=None, metavar="DATASET",
                   help="after training, the action error on this dataset's episodes (held-out expert trials, exported "
                        "with the same features), teacher-forced; written beside the checkpoint and into the trial "
                        "metadata of the learned agent")
    p.add_argument("--transition-weight", type=float, default=1.0, metavar="W",
                   help="a learned mode's dataset (kpam2-export --phases): draw the frames around each change of "
                        "phase W times as often (default 1: uniform)")
    p.add_argument("--keyframe-weight", type=float, default=1.0, metavar="W",
                   help="draw the frames around the expert's largest action changes (its decisions: a slide "
                        "stopped on a dip) W times as often (default 1: uniform)")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch's CPU threads (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _main_process() -> bool:
    """Before the accelerator exists: rank 0 of an ``accelerate launch``, or a lone process."""
    return os.environ.get("RANK", "0") == "0"


def main(argv: list[str] | None = None) -> int:
    offline_quiet_lerobot()
    # torch's OpenMP workers spin while they wait for work: beside another busy process on few cores they
    # spin against each other and a step takes many times longer. Waiting passively costs nothing alone. It
    # is read when an OpenMP runtime loads, so before anything imports torch or the agents (small_gicp).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    args = _parser().parse_args(argv)
    try:
        if args.threads is not None and args.threads < 1:
            raise TrainError("--threads must be at least 1")
        dataset, out = Path(args.dataset), Path(args.out)
        if not (dataset / "meta" / "info.json").is_file():
            raise TrainError(f"{dataset}: not a LeRobot dataset (no meta/info.json)")
        if out.exists():
            raise TrainError(f"{out} already exists: choose a new --out")
        if args.steps < 1 or args.batch_size < 1:
            raise TrainError("--steps and --batch-size must be at least 1")
        for flag, value in (("--transition-weight", args.transition_weight), ("--keyframe-weight", args.keyframe_weight)):
            if not math.isfinite(value) or value <= 0:
                raise TrainError(f"{flag} must be a positive number")
        if args.threads is not None:
            import torch

            torch.set_num_threads(args.threads)
        if args.device not in ("auto", "cpu", "cuda"):
            raise TrainError(f"--device {args.device}: expected auto, cpu or cuda")
        options = dict(_parse_option(o) for o in args.option)
        if args.eval and not (Path(args.eval) / "meta" / "info.json").is_file():
            raise TrainError(f"--eval {args.eval}: not a LeRobot dataset (no meta/info.json)")
        accelerator = make_accelerator(args.device)
        model_dir = train(dataset, args.policy, args.steps, out, args.batch_size, args.seed, args.device, options,
                          args.save_every, progress=not args.quiet, accelerator=accelerator,
                          transition_weight=args.transition_weight, keyframe_weight=args.keyframe_weight)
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
        print(f"kpam2-train: {args.policy} trained {args.steps} steps on {accelerator.device.type}"
              f"{f' in {n} processes (batch {args.batch_size} each)' if n > 1 else ''} -> {model_dir}")
        print(f"  evaluate: kpam2-record --agent lerobot:{model_dir} ...")
    return 0


if __name__ == "__main__":
    sys.exit(main())
