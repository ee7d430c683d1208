"""The open-loop baseline of paper Sec. V-C: after the kinematic pick-and-place, always command a
downward motion of p_peg_end, whatever the sensors say."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import register_agent


@dataclass(frozen=True)
class OpenLoopConfig:
    rate_hz: float = 100.0
    speed: float = 0.01  # m/s, downward along the nominal z


class OpenLoopAgent:
    name = "open_loop"

    def __init__(self, config: OpenLoopConfig):
        self.config = config
        self.rate_hz = config.rate_hz

    def reset(self, obs: KeypointObservation) -> None:
        pass

    def act(self, obs: KeypointObservation) -> AgentOutput:
        return AgentOutput(np.array([0.0, 0.0, -self.config.speed, 0.0, 0.0, 0.0]), "descend")

    def config_dict(self) -> dict:
        return asdict(self.config)


@register_agent("open_loop", OpenLoopConfig, tasks=("peg_hole",))
def _make(config: OpenLoopConfig, spec: str) -> OpenLoopAgent:
    return OpenLoopAgent(config)
