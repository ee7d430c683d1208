"""Resampling a bag's mixed-rate topics onto the agent's ticks, streaming (``recorders.bag_import``).

Each topic the mapping reads is a ``Stream`` of stamped samples (a vector, or a pose as [x, y, z, qx, qy, qz,
qw]). Ticks are whole multiples of the agent period in stamp time (ns), so a log recorded at the agent rate
is sampled where it was recorded. A tick is decided once every stream has a sample at or after it, or once
the stamps seen have run ``max_staleness`` past it (a topic that dropped out): ``linear`` interpolates between
the samples around the tick, ``hold`` takes the last one before it; where those samples are further apart
(linear) or older (hold) than ``max_staleness``, the stream has no value and the tick is a gap. Commands
always hold (a command holds until the next one). Latched streams (/tf_static, target poses) give their
latest value whatever its age. Memory: each stream keeps the samples from the one before the next tick on.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np


class StampError(ValueError):
    """Stamps that run backwards on a topic; ``str()`` is one line."""


def slerp_pose(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """The pose ``s`` of the way from ``a`` to ``b`` (7-vectors): translation linear, rotation along the
    shorter great arc of the quaternions."""
    qa, qb = a[3:], b[3:]
    dot = float(qa @ qb)
    if dot < 0.0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        q = qa + s * (qb - qa)
    else:
        theta = np.arccos(min(dot, 1.0))
        q = (np.sin((1 - s) * theta) * qa + np.sin(s * theta) * qb) / np.sin(theta)
    return np.concatenate([a[:3] + s * (b[:3] - a[:3]), q / np.linalg.norm(q)])


@dataclass
class Stream:
    name: str  # what the errors call it: the topic (and the frame for /tf)
    pose: bool = False  # samples are 7-vector poses
    hold: bool = False  # hold the last sample, never interpolate (commands)
    latched: bool = False  # the latest sample at or before the tick, whatever its age (static frames, targets)
    samples: deque = field(default_factory=deque)  # (ns, value), stamps non-decreasing
    first_ns: int | None = None

    def add(self, ns: int, value: np.ndarray) -> None:
        if self.samples and ns < self.samples[-1][0]:
            raise StampError(f"{self.name}: stamps run backwards ({self.samples[-1][0] / 1e9:.6f} s, then "
                             f"{ns / 1e9:.6f} s)")
        if self.first_ns is None:
            self.first_ns = ns
        self.samples.append((ns, value))

    @property
    def last_ns(self) -> int | None:
        return self.samples[-1][0] if self.samples else None

    def value_at(self, tk: int, stale_ns: int, linear: bool) -> np.ndarray | None:
        """The stream's value at tick ``tk`` (ns), or None (no sample near enough: a gap)."""
        before = after = None
        for ns, value in self.samples:
            if ns <= tk:
                before = (ns, value)
            else:
                after = (ns, value)
                break
        if before is None:
            return None
        if self.latched:
            return before[1]
        if before[0] == tk or self.hold or not linear:
            return before[1] if tk - before[0] <= stale_ns else None
        if after is None or after[0] - before[0] > stale_ns:
            return None
        s = (tk - before[0]) / (after[0] - before[0])
        if self.pose:
            return slerp_pose(before[1], after[1], s)
        return before[1] + s * (after[1] - before[1])

    def trim(self, tk: int) -> None:
        """Drop the samples no later tick needs: all but the last at or before ``tk``."""
        while len(self.samples) > 1 and self.samples[1][0] <= tk:
            self.samples.popleft()


class Resampler:
    """Ticks every ``dt_ns`` from the first multiple of it at which every stream has a sample."""

    def __init__(self, streams: dict[str, Stream], dt_ns: int, stale_ns: int, linear: bool):
        self.streams = streams
        self.dt_ns, self.stale_ns, self.linear = dt_ns, stale_ns, linear
        self.next_tick: int | None = None
        self.clock_ns: int | None = None  # the latest stamp seen on any stream

    def push(self, key: str, ns: int, value: np.ndarray) -> list[tuple[int, dict | None]]:
        """Add one sample; the ticks now decided, each ``(tk, {key: value})`` or ``(tk, None)`` for a gap."""
        self.streams[key].add(ns, value)
        if self.clock_ns is not None and ns <= self.clock_ns:
            return []  # the stamps seen have not moved on: no tick is newly decided
        self.clock_ns = ns
        if self.next_tick is not None and ns < self.next_tick:
            return []
        return self._decided(final=False)

    def flush(self) -> list[tuple[int, dict | None]]:
        """The ticks left at the end of the bag, up to the last stamp seen."""
        return self._decided(final=True)

    def _decided(self, final: bool) -> list[tuple[int, dict | None]]:
        if self.next_tick is None:
            firsts = [s.first_ns for s in self.streams.values()]
            if any(f is None for f in firsts):
                return []
            self.next_tick = -(-max(firsts) // self.dt_ns) * self.dt_ns
        out = []
        while self.next_tick <= self.clock_ns:
            tk = self.next_tick
            waiting = any(not s.latched and s.last_ns < tk for s in self.streams.values())
            if waiting and not final and self.clock_ns < tk + self.stale_ns:
                break
            values = {k: s.value_at(tk, self.stale_ns, self.linear) for k, s in self.streams.items()}
            out.append((tk, None if any(v is None for v in values.values()) else values))
            for s in self.streams.values():
                s.trim(tk)
            self.next_tick = tk + self.dt_ns
        return out
