"""An agent as a trial's metadata names it (``agent``: the ``--agent`` spec, ``NAME`` or ``NAME:PATH``).

Agents made from a checkpoint (``policies.agents``: ``lerobot:PATH``, ``handover:PATH``) are learned, wholly
or in part; file names and tables name them by their run and checkpoint, not by every folder of the path.
No numpy here: the recorder's command line reads it before any trial runs.
"""

from __future__ import annotations

CHECKPOINT_AGENTS = ("lerobot", "handover")


def checkpoint_spec(spec: str) -> tuple[str, str] | None:
    """``(agent name, checkpoint path)`` of a spec that names a checkpoint; None for any other agent."""
    kind, sep, where = str(spec).partition(":")
    return (kind, where) if sep and kind in CHECKPOINT_AGENTS else None
