"""Several learned agents as one: ``ensemble:PATH1,PATH2,...`` drives with the mean of their actions.

    kpam2-record --agent ensemble:runs/a/checkpoints/last/pretrained_model,runs/b/checkpoints/last/pretrained_model

Policies trained on the same dataset with different seeds fit the expert's frames equally well and
still fail different trials closed loop: their errors off the expert's states are partly independent,
and the mean of several cancels part of them. Every member sees every observation (each keeps its own
history features); they must share the control rate. The phase recorded is the first member's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kpam2_data.agent_spec import checkpoint_paths
from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase, AgentError, register_agent
from policies.agents.lerobot_agent import LeRobotAgentConfig
from policies.agents.lerobot_agent import _make as lerobot_factory


@dataclass(frozen=True)
class EnsembleConfig(LeRobotAgentConfig):
    pass


class EnsembleAgent(AgentBase):
    def __init__(self, config: EnsembleConfig, members: list):
        self.config = config
        self.members = members
        rates = sorted({m.rate_hz for m in self.members})
        if len(rates) != 1:
            raise AgentError(f"ensemble members run at different rates ({', '.join(f'{r:g}' for r in rates)} Hz)")
        self.rate_hz = rates[0]
        self.name = "ensemble:" + ",".join(str(m.path) for m in members)
        self.fit_error = ""

    def check_task(self, task: str) -> None:
        for m in self.members:
            m.check_task(task)

    def reset(self, obs: KeypointObservation) -> None:
        for m in self.members:
            m.reset(obs)

    def act(self, obs: KeypointObservation) -> AgentOutput:
        outs = [m.act(obs) for m in self.members]
        twist = np.mean([o.twist for o in outs], axis=0)
        wrench = None if outs[0].wrench is None else np.mean([o.wrench for o in outs], axis=0)
        done = sum(o.done for o in outs) * 2 > len(outs)  # a majority lets go
        return AgentOutput(twist, f"ensemble:{outs[0].phase}", done, wrench)

    def config_dict(self) -> dict:
        return {"members": [m.config_dict() for m in self.members], **asdict(self.config)}


@register_agent("ensemble", EnsembleConfig)
def _make(config: EnsembleConfig, spec: str) -> EnsembleAgent:
    paths = checkpoint_paths(spec)
    if len(paths) < 2:
        raise AgentError("agent 'ensemble' needs two or more checkpoints: --agent ensemble:PATH1,PATH2")
    return EnsembleAgent(config, [lerobot_factory(config, f"lerobot:{p}") for p in paths])
