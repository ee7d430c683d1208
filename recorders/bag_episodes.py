"""Which ticks of a bag make which episode, and how each ended (``recorders.bag_import``).

Episodes: the whole bag; spans opened and closed by a topic (std_msgs Bool: true opens, false closes;
String: a non-empty text opens an episode of that name, an empty one closes it); or the rows of a CSV
(``bag, start_s, end_s[, episode]``, seconds from the bag's start). Outcomes: a CSV (``episode, success[,
reason, progress]``), a topic (Bool: success; String: ``success``, or ``failure`` / ``failure: <reason>``,
the last one sent between an episode's start and the next's), one flag for all, or none (unlabeled).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

from recorders.bag_mapping import Mapping
from recorders.bag_topics import BagError

_TRUE = {"1", "true", "yes", "success", "succeeded"}
_FALSE = {"0", "false", "no", "failure", "failed"}


def _bool(text: str, where: str) -> bool:
    value = text.strip().lower()
    if value in _TRUE | _FALSE:
        return value in _TRUE
    raise BagError(f"{where}: success must be true or false, got {text!r}")


def _read_csv(path: Path, need: tuple[str, ...]) -> list[dict]:
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
            header = rows[0].keys() if rows else []
    except OSError as err:
        raise BagError(f"{path}: cannot read: {err.strerror or err}") from None
    except csv.Error as err:
        raise BagError(f"{path}: not a CSV file: {err}") from None
    missing = [c for c in need if c not in header]
    if missing:
        raise BagError(f"{path}: no column {missing[0]!r} (columns: {', '.join(header) or 'none'})")
    return rows


@dataclass
class Episodes:
    """The episode each tick belongs to: ``at(tk)`` is its name, or None between episodes."""

    bag: str
    kind: str
    spans: list[tuple[int, int, str]] = field(default_factory=list)  # CSV: (start ns, end ns, name)
    events: list[tuple[int, str | None]] = field(default_factory=list)  # topic: (ns, name to open, or None: close)
    count: int = 0
    current: str | None = None

    @classmethod
    def for_bag(cls, m: Mapping, bag: str, start_ns: int) -> Episodes:
        ep = cls(bag, m.split)
        if m.split == "csv":
            for k, row in enumerate(r for r in _read_csv(m.split_csv, ("bag", "start_s", "end_s")) if r["bag"] == bag):
                try:
                    a, b = float(row["start_s"]), float(row["end_s"])
                except ValueError:
                    raise BagError(f"{m.split_csv}: start_s/end_s of bag {bag!r} must be numbers") from None
                name = row.get("episode") or f"{bag}_{k:03d}"
                ep.spans.append((start_ns + int(round(a * 1e9)), start_ns + int(round(b * 1e9)), name))
        return ep

    def event(self, ns: int, msg) -> None:
        """A message of the split topic."""
        data = msg.data
        if isinstance(data, bool):
            self.events.append((ns, f"{self.bag}_{len(self.events):03d}" if data else None))
        else:
            self.events.append((ns, str(data) or None))

    def at(self, tk: int) -> str | None:
        if self.kind == "bag":
            return self.bag
        if self.kind == "csv":
            return next((name for a, b, name in self.spans if a <= tk <= b), None)
        while self.events and self.events[0][0] <= tk:
            self.current = self.events.pop(0)[1]
        return self.current


@dataclass
class Outcomes:
    kind: str
    flag: tuple[bool, str] | None = None
    table: dict[str, tuple[bool, str, float]] = field(default_factory=dict)
    sent: list[tuple[int, bool, str]] = field(default_factory=list)  # topic: (ns, success, reason)

    @classmethod
    def for_mapping(cls, m: Mapping) -> Outcomes:
        out = cls(m.outcome_kind, flag=m.outcome_flag)
        if m.outcome_kind == "csv":
            for row in _read_csv(m.outcome_csv, ("episode", "success")):
                success = _bool(row["success"], f"{m.outcome_csv} episode {row['episode']!r}")
                reason = (row.get("reason") or "").strip() or ("" if success else "failed")
                progress = float(row["progress"]) if (row.get("progress") or "").strip() else math.nan
                out.table[row["episode"]] = (success, reason, progress)
        return out

    def event(self, ns: int, msg) -> None:
        data = msg.data
        if isinstance(data, bool):
            self.sent.append((ns, data, "" if data else "failed"))
            return
        head, _, reason = str(data).partition(":")
        success = _bool(head, "outcome topic")
        self.sent.append((ns, success, reason.strip() or ("" if success else "failed")))

    def of(self, name: str, start_ns: int, next_ns: float) -> tuple[bool, str, float] | None:
        """The outcome of the episode ``name`` that began at ``start_ns`` (the next one at ``next_ns``)."""
        if self.kind == "flag":
            return (*self.flag, math.nan)
        if self.kind == "csv":
            return self.table.get(name)
        if self.kind == "topic":
            told = [(s, r) for ns, s, r in self.sent if start_ns <= ns < next_ns]
            return (*told[-1], math.nan) if told else None
        return None
