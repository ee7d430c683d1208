"""The trial loop's listener: what ``recorders.episode.run_trial`` tells whoever records a trial.

Its own module, free of the simulator, so that a recorder (``recorders.mcap_recorder``) is written against
this interface without importing DART.
"""

from __future__ import annotations

import numpy as np


class Recorder:
    """What the trial loop tells whoever records it. The base class records nothing."""

    def start(self, trial_meta: dict, static_frames: list[tuple[str, str, np.ndarray]],
              pick: tuple[np.ndarray, list] | None = None) -> None:
        """Called once before t = 0 with the metadata and the frames that never move
        (parent, child, T_parent_child); for a trial that picked its object up, ``pick``: the trial times
        (s, negative) and the ``recorders.pick.PickSample``s of the pick and the carry."""

    def agent_tick(self, tick: dict) -> None: ...

    def point_cloud(self, t: float, points_world: np.ndarray) -> None:
        """The depth camera's capture (N, 3, world frame), for agents that asked for one."""

    def static_frames(self, t: float, frames: list[tuple[str, str, np.ndarray]]) -> None:
        """More frames that never move, known only at ``t`` (an agent's fitted keypoints)."""

    def finish(self, outcome: dict) -> None: ...
