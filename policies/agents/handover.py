"""A hand-written agent that hands over to a learned one at a phase: ``handover:PATH``.

    kpam2-record --agent handover:RUN/checkpoints/last/pretrained_model --agent-option from_phase=lock

The kpam2 agent drives until it first enters ``from_phase``; from that tick on, the LeRobot checkpoint at
PATH drives for the rest of the trial. Handed over at each phase in turn, it says which part of the task a
learned policy cannot do (the learned trials alone say only that it failed). It is also the paper's own
learned agent (Sec. V, "following almost exactly the setup of Tang et al. 2015": a learned policy for the
contact phase, after a scripted search), with ``from_phase`` where its learned part begins.

The learned agent sees every observation from the first tick, so at the handover its history features
and its learned mode's memory are what its training frames held at that point of an expert's trial (the
mode's memory, where the checkpoint has one, is the expert's phase until then, as in the export). The trial
runs at the checkpoint's rate: the kpam2 agent is built at it. The phase recorded after the handover is
``learned:<the learned agent's phase>``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase, AgentError, make_agent, register_agent
from policies.agents.lerobot_agent import LeRobotAgentConfig

LEARNED = "learned:"  # the recorded phase's prefix once the learned agent drives


@dataclass(frozen=True)
class HandoverConfig(LeRobotAgentConfig):
    expert: str = "kpam2"  # the agent that drives first
    from_phase: str = "lock"  # the expert's phase at which the learned agent takes over
    # after the handover the expert goes on in shadow (following the robot, as DAgger's does) and its phase is
    # the learned mode's memory: how the learned motions do with their mode right, apart from predicting it
    expert_mode: bool = False


class HandoverAgent(AgentBase):
    def __init__(self, config: HandoverConfig, checkpoint: str, task: str):
        self.config = config
        mine = {f.name for f in fields(LeRobotAgentConfig)}
        self.learner = make_agent(f"lerobot:{checkpoint}", {k: v for k, v in asdict(config).items() if k in mine}, task)
        self.rate_hz = self.learner.rate_hz
        follow = {"follow": True} if config.expert_mode else {}
        self.expert = make_agent(config.expert, {"rate_hz": self.rate_hz, **follow}, task)
        self.name = f"handover:{checkpoint}"
        self.fit_error = ""
        self.learning = False

    def reset(self, obs: KeypointObservation) -> None:
        self.expert.reset(obs)
        self.learner.reset(obs)
        self.learning = False

    def act(self, obs: KeypointObservation) -> AgentOutput:
        frame = self.learner.observation_frame(obs)  # every tick: the learner's history goes on
        expert = self.expert.act(obs) if not self.learning or self.config.expert_mode else None
        if not self.learning:
            if expert.phase != self.config.from_phase:
                self.learner.phase = expert.phase  # its mode's memory, as the export builds it from the expert's log
                return expert
            self.learning = True
            self.learner.policy.reset()  # nothing queued: its first chunk starts at the handover
        out = self.learner.act_on(frame)
        if expert is not None:
            self.learner.phase = expert.phase
        return AgentOutput(out.twist, LEARNED + out.phase, out.done, out.wrench)

    def config_dict(self) -> dict:
        c = self.config
        return {**self.learner.config_dict(), "expert": c.expert, "from_phase": c.from_phase,
                "expert_mode": c.expert_mode, "expert_config": self.expert.config_dict()}


@register_agent("handover", HandoverConfig, tasks=("peg_hole",))
def _make(config: HandoverConfig, spec: str) -> HandoverAgent:
    checkpoint = spec.split(":", 1)[1] if ":" in spec else ""
    if not checkpoint:
        raise AgentError("agent 'handover' needs a checkpoint: --agent handover:RUN_DIR/checkpoints/last/pretrained_model")
    return HandoverAgent(config, checkpoint, "peg_hole")
