"""The touch fixture task's agent (``tests/test_adding_a_task.py``): over the perceived pad, then down at a
constant speed until the virtual sensor feels the pad push up."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase, register_agent


@dataclass(frozen=True)
class TouchConfig:
    rate_hz: float = 100.0
    gain: float = 4.0  # 1/s towards the line above the pad
    speed: float = 0.01  # m/s down
    touch_force: float = 2.0  # N up on the tip: touched


class TouchAgent(AgentBase):
    name = "kpam2"

    def reset(self, obs: KeypointObservation) -> None:
        pass

    def act(self, obs: KeypointObservation) -> AgentOutput:
        c = self.config
        if obs.wrench[2] > c.touch_force:
            return AgentOutput(np.zeros(6), "touched", done=True)
        offset = obs["p_tip"].position - obs["p_pad"].position
        return AgentOutput(np.array([-c.gain * offset[0], -c.gain * offset[1], -c.speed, 0.0, 0.0, 0.0]), "descend")


@register_agent("kpam2", TouchConfig, tasks=("touch",))
def _make(config: TouchConfig, spec: str) -> TouchAgent:
    return TouchAgent(config)
