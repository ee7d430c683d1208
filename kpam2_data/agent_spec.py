"""An agent as a trial's metadata names it (``agent``: the ``--agent`` spec, ``NAME`` or ``NAME:PATH``).

Agents made from a checkpoint (``policies.agents``: ``lerobot:PATH``, ``handover:PATH``, and from several,
``ensemble:PATH,PATH,...``) are learned, wholly or in part; file names and tables name them by their run and
checkpoint, not by every folder of the path.
No numpy here: the recorder's command line reads it before any trial runs.
"""

from __future__ import annotations

CHECKPOINT_AGENTS = ("lerobot", "handover", "ensemble")
MANY_CHECKPOINTS = ("ensemble",)  # their PATH is a comma-separated list


def checkpoint_spec(spec: str) -> tuple[str, str] | None:
    """``(agent name, checkpoint path)`` of a spec that names a checkpoint; None for any other agent."""
    kind, sep, where = str(spec).partition(":")
    return (kind, where) if sep and kind in CHECKPOINT_AGENTS else None


def checkpoint_paths(spec: str) -> list[str]:
    """The checkpoint paths a spec names: one, several for an ensemble, none for any other agent."""
    named = checkpoint_spec(spec)
    if named is None:
        return []
    kind, where = named
    return [p for p in where.split(",") if p] if kind in MANY_CHECKPOINTS else [where]
