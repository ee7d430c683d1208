"""Imitation data path and training speed, each against a baseline run in the same process.

    .venv/bin/python bench/imitation.py [--runs DIR] [--trials 6] [--steps 100] [--batch-size 64] [--ticks 300]

1. export: frames/s of ``kpam2-export`` (bulk read, resample, LeRobot's writer) against decoding the
   same trial files alone (``load_trial``), and against LeRobot's writer alone on the same frames held
   in memory (``add_frame`` + ``save_episode``): that is the floor through LeRobot's API; and that writer
   again as LeRobot ships it, which embeds images row by row even in a dataset without any (the export skips it).
2. training: ACT steps/s of ``kpam2-train``'s loop with the in-memory window sampler, against the
   same model, batch size and optimizer fed by LeRobot's ``LeRobotDataset`` with ``delta_timestamps``
   through a ``DataLoader`` (lerobot-train's data path; num_workers 0 on 2 cores).
3. inference: the learned agent's ACT call a tick against LeRobot's ``select_action``, on the same frames.
Without ``--runs`` it first records ``--trials`` printed kpam2 trials into a temporary folder.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def _steps_per_s(policy, pre, optimizer, batches, steps: int, grad_clip: float) -> float:
    from policies.imitation import optimizer_step

    policy.train()
    start = time.perf_counter()
    for _ in range(steps):
        optimizer_step(policy, pre, optimizer, next(batches), grad_clip)
    return steps / (time.perf_counter() - start)


def writer_floor(episodes: list[dict], root: Path, fps: int, stock: bool = False) -> tuple[float, float]:
    """Seconds LeRobot's writer takes for ``episodes`` held in memory (the floor through its API), and
    the part of them spent in ``save_episode``; ``stock``: with LeRobot's own ``embed_images``."""
    from lerobot.datasets import dataset_writer

    ours = dataset_writer.embed_images
    if stock:
        dataset_writer.embed_images = getattr(ours, "stock", ours)
    try:
        return _write(episodes, root, fps)
    finally:
        dataset_writer.embed_images = ours


def _write(episodes: list[dict], root: Path, fps: int) -> tuple[float, float]:
    from kpam2_data.lerobot_export import features
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    start, saving = time.perf_counter(), 0.0
    ds = LeRobotDataset.create("local/floor", fps, features(), root=root, robot_type="franka_panda", use_videos=False)
    for frames in episodes:
        for k in range(len(next(iter(frames.values())))):
            ds.add_frame({key: frames[key][k] for key in frames} | {"task": "bench"})
        t = time.perf_counter()
        ds.save_episode()
        saving += time.perf_counter() - t
    ds.finalize()
    return time.perf_counter() - start, saving


def pre_frames(columns: dict, n: int) -> list[dict]:
    """The first ``n`` frames' observations, each a batch of one as the learned agent builds it."""
    import torch

    keys = [k for k in ("observation.state", "observation.environment_state") if k in columns]
    return [{k: torch.from_numpy(np.asarray(columns[k][i], dtype=np.float32)[None]) for k in keys}
            for i in range(min(n, len(columns[keys[0]])))]


def _inference(fresh, frames: list[dict], torch) -> None:
    """The learned agent's ACT call a tick (a frozen trace of the model, ``LeRobotAgent.select_action``)
    against LeRobot's ``select_action`` on the same frames, one thread, as a recording worker runs it."""
    from policies.agents.lerobot_agent import traced_first_action

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    policy, pre, _ = fresh()
    policy.eval()
    batches = [pre(dict(f)) for f in frames]
    traced = traced_first_action(policy.model, batches[0])
    with torch.inference_mode():
        start = time.perf_counter()
        stock = [policy.select_action(b) for b in batches]
        stock_s = time.perf_counter() - start
        start = time.perf_counter()
        ours = [traced(b) for b in batches]
        ours_s = time.perf_counter() - start
    same = all(torch.equal(a, b) for a, b in zip(stock, ours))
    print(f"inference (ACT, one thread, {len(batches)} ticks): LeRobot's select_action {1e3 * stock_s / len(batches):.2f} ms "
          f"a tick, the agent's traced model {1e3 * ours_s / len(batches):.2f} ms; ratio {stock_s / ours_s:.2f}; "
          f"the same numbers: {same}")
    torch.set_num_threads(threads)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", help="folder of trial files (default: record --trials new ones)")
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--ticks", type=int, default=300, help="frames the inference is timed on")
    args = ap.parse_args()

    from kpam2_data.lerobot_env import offline_quiet_lerobot

    offline_quiet_lerobot()
    import torch
    from kpam2_data.lerobot_export import episode_frames, export, select_trials, trial_files
    from kpam2_data.trial_arrays import load_trial
    from recorders.cli import main as record

    tmp = Path(tempfile.mkdtemp(prefix="kpam2-bench-"))
    runs = Path(args.runs) if args.runs else tmp / "runs"
    if not args.runs:
        record(["--category", "printed", "--trials", str(args.trials), "--workers", "2", "--quiet", "--no-table",
                "--out", str(runs)])
    files = [i.path for i in select_trials(trial_files([str(runs)])).infos]

    start = time.perf_counter()
    frames_decoded = sum(len(load_trial(f)) for f in files)
    decode_s = time.perf_counter() - start
    start = time.perf_counter()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # imported once, before either is timed
    import_s = time.perf_counter() - start
    start = time.perf_counter()
    summary = export(files, tmp / "ds", "local/bench", 50, progress=False)
    export_s = time.perf_counter() - start
    start = time.perf_counter()
    episodes = [episode_frames(f, 50)[0] for f in files]
    read_s = time.perf_counter() - start
    floor_s, save_s = writer_floor(episodes, tmp / "floor", 50)
    stock_s, _ = writer_floor(episodes, tmp / "stock", 50, stock=True)
    frames = summary["frames"]
    print(f"export: {len(files)} trials, {frames} frames in {export_s:.2f} s = {frames / export_s:,.0f} frames/s")
    print(f"  decoding alone (load_trial, every topic): {decode_s:.2f} s = {frames_decoded / decode_s:,.0f} ticks/s; "
          f"export/decode time {export_s / decode_s:.2f}")
    print(f"  export's own read + resample: {read_s:.2f} s; LeRobot's writer alone on those in-memory arrays "
          f"(create, add_frame, save_episode, finalize): {floor_s:.2f} s = {frames / floor_s:,.0f} frames/s, "
          f"of which save_episode {save_s:.2f} s ({save_s / len(episodes):.2f} s per episode)")
    print(f"  export / writer floor time ratio {export_s / floor_s:.2f} (target <= 1.3); "
          f"importing LeRobot once, before both: {import_s:.2f} s")
    print(f"  LeRobot's writer as shipped (embed_images row by row): {stock_s:.2f} s; "
          f"export / stock writer time ratio {export_s / stock_s:.2f}")

    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from policies.dataset import load_columns
    from policies.imitation import policy_config
    from policies.windows import WindowSampler

    meta, columns, episode_index = load_columns(tmp / "ds", "local/bench")
    cfg = policy_config("act", "cpu", {})
    deltas = {"action": cfg.action_delta_indices}

    def fresh():
        torch.manual_seed(0)
        policy = make_policy(cfg, ds_meta=meta)
        pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
        return policy, pre, cfg.get_optimizer_preset().build(policy.get_optim_params())

    sampler = WindowSampler(columns, episode_index, deltas, 0)

    def ours():
        while True:
            yield {k: torch.from_numpy(v) for k, v in sampler.batch(args.batch_size).items()}

    ds = LeRobotDataset("local/bench", root=tmp / "ds",
                        delta_timestamps={"action": [i / meta.fps for i in cfg.action_delta_indices]})
    loader = torch.utils.data.DataLoader(ds, batch_size=args.batch_size, shuffle=True, num_workers=0, drop_last=True)

    def theirs():
        while True:
            yield from loader

    grad_clip = cfg.get_optimizer_preset().grad_clip_norm
    fast = _steps_per_s(*fresh(), ours(), args.steps, grad_clip)
    slow = _steps_per_s(*fresh(), theirs(), args.steps, grad_clip)
    print(f"train (ACT, batch {args.batch_size}, {args.steps} steps): numpy windows {fast:.1f} steps/s, "
          f"LeRobotDataset + delta_timestamps {slow:.1f} steps/s; ratio {fast / slow:.2f}")
    _inference(fresh, pre_frames(columns, args.ticks), torch)
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
