"""The kpam2 place agent (kPAM 2.0 on kPAM's mug task): ``p_bottom`` is brought onto ``p_target`` and put
down by force, not by a height.

In the nominal frame (at the perceived target, z up): the bottom's horizontal offset and its rotation
against the target's (the handle's heading) are servoed to zero while it descends at ``speed``, and at
``slow_speed`` once the bottom is within ``slow_above`` of the target as perceived; the descent
ends when the virtual sensor at ``p_bottom`` feels the coaster push up with ``contact_force`` (low-passed
over ``filter_time``): then the agent is done and the runner releases the mug. A mug taller or shorter than
its keypoints say, or a coaster perceived too high or too low, is put down all the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase, register_agent


@dataclass(frozen=True)
class Kpam2PlaceConfig:
    rate_hz: float = 100.0
    speed: float = 0.02  # m/s down
    # m/s down within slow_above of the perceived target: a mug welded in the hand (one that lay on its side)
    # landed at 2 cm/s with the arm's momentum in one step, 121 N on the wrist; slow_above covers the mug's and
    # the coaster's detection errors (5 mm each) and a mug turned a few degrees in the hand by the grasp
    slow_speed: float = 0.005
    slow_above: float = 0.02  # m
    gain: float = 3.0  # 1/s on the horizontal offset and the rotation
    max_lateral_speed: float = 0.02  # m/s
    contact_force: float = 3.0  # N up on the virtual sensor: the mug stands on something
    filter_time: float = 0.03  # s, the wrench's low-pass before the threshold
    max_descent: float = 0.08  # m below the start: nothing was felt, give up (the runner releases it there)


class Kpam2PlaceAgent(AgentBase):
    name = "kpam2"

    def reset(self, obs: KeypointObservation) -> None:
        self.z_start = obs["p_bottom"].position[2]
        self.fz = 0.0

    def act(self, obs: KeypointObservation) -> AgentOutput:
        c = self.config
        alpha = min(1.0, 1.0 / (c.rate_hz * c.filter_time))
        self.fz += alpha * (obs.wrench[2] - self.fz)
        bottom, target = obs["p_bottom"], obs["p_target"]
        if self.fz >= c.contact_force:
            return AgentOutput(np.zeros(6), "placed", done=True)
        if self.z_start - bottom.position[2] > c.max_descent:
            return AgentOutput(np.zeros(6), "no_contact", done=True)
        v = c.gain * (target.position[:2] - bottom.position[:2])
        norm = np.linalg.norm(v)
        if norm > c.max_lateral_speed:
            v *= c.max_lateral_speed / norm
        w = c.gain * se3.so3_log(target.rotation @ bottom.rotation.T)
        speed = c.slow_speed if bottom.position[2] - target.position[2] < c.slow_above else c.speed
        return AgentOutput(np.array([v[0], v[1], -speed, *w]), "descend")


@register_agent("kpam2", Kpam2PlaceConfig, tasks=("place",))
def _make(config: Kpam2PlaceConfig, spec: str) -> Kpam2PlaceAgent:
    return Kpam2PlaceAgent(config)
