"""The training batches of ``kpam2-train``: a dataset held in memory as numpy columns, the windows that a
policy's ``delta_indices`` ask for (gathered with numpy, with the same clamping and ``*_is_pad`` masks at
episode ends as ``LeRobotDataset``), the frames drawn for each batch and the weights they are drawn by."""

from __future__ import annotations

import numpy as np

KEYFRAME_QUANTILE = 0.95  # --keyframe-weight: the frames whose action changed more than this share of the others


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


class FrameBatches:
    """The window loader's batches of frame indices: drawn with replacement (by ``weights`` where given),
    one batch at a time from one seeded generator, so that the first N batches are the same whatever the
    number asked for and a run resumed at step k draws what an uninterrupted run would (``skip``: the
    batches already trained on, drawn and dropped). ``batch_size`` and ``drop_last`` are what accelerate's
    ``BatchSamplerShard`` reads to deal the batches out to its processes."""

    drop_last = True

    def __init__(self, n_frames: int, batch_size: int, n_batches: int, seed: int,
                 weights: np.ndarray | None = None, skip: int = 0):
        import torch

        w = torch.ones(n_frames, dtype=torch.float64) if weights is None else torch.as_tensor(weights, dtype=torch.float64)
        self.cdf = torch.cumsum(w, 0)
        self.batch_size, self.n_batches, self.seed, self.skip = batch_size, n_batches, seed, skip

    def __len__(self) -> int:
        return self.n_batches - self.skip

    def __iter__(self):
        import torch

        generator = torch.Generator().manual_seed(self.seed)
        last = len(self.cdf) - 1
        for b in range(self.n_batches):
            u = torch.rand(self.batch_size, generator=generator, dtype=torch.float64) * self.cdf[-1]
            if b >= self.skip:  # inverse CDF: frame i is drawn with probability w_i / sum(w)
                yield torch.searchsorted(self.cdf, u, right=True).clamp_(max=last).tolist()


def window_loader(sampler: WindowSampler, batch_size: int, n_batches: int, seed: int,
                  weights: np.ndarray | None = None, skip: int = 0):
    """A DataLoader of ``n_batches`` batches (less the first ``skip``) of windows around frames drawn at
    random (``FrameBatches``). ``accelerator.prepare`` shards its batches across processes, as
    ``lerobot-train``'s loader."""
    from torch.utils.data import DataLoader

    batches = FrameBatches(len(sampler), batch_size, n_batches, seed, weights, skip)
    return DataLoader(_Windows(sampler), batch_sampler=batches, collate_fn=_as_tensors)
