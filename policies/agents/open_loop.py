"""The open-loop baselines of paper Sec. V-C, after the kinematic pick-and-place: for peg-hole, always
command a downward motion of p_peg_end, whatever the sensors say; for wiping, replay a planned
trajectory of the eraser."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase, register_agent


@dataclass(frozen=True)
class OpenLoopConfig:
    rate_hz: float = 100.0
    speed: float = 0.01  # m/s, downward along the nominal z


class OpenLoopAgent(AgentBase):
    name = "open_loop"

    def reset(self, obs: KeypointObservation) -> None:
        pass

    def act(self, obs: KeypointObservation) -> AgentOutput:
        return AgentOutput(np.array([0.0, 0.0, -self.config.speed, 0.0, 0.0, 0.0]), "descend")


@register_agent("open_loop", OpenLoopConfig, tasks=("peg_hole",))
def _make(config: OpenLoopConfig, spec: str) -> OpenLoopAgent:
    return OpenLoopAgent(config)


@dataclass(frozen=True)
class OpenLoopWipingConfig:
    rate_hz: float = 100.0
    # The paper's baseline: the plan on the perceived surface, run by the joint servo. ``soft_press``: the plan
    # press_depth below it on the keypoint impedance instead, a built-in press that forgives a vertical error
    # (not the paper's baseline: kept to measure what the press is worth).
    soft_press: bool = False
    press_depth: float = 0.0125  # m below the perceived edge's height with soft_press: 10 N at the impedance's 800 N/m
    descend_time: float = 4.0  # s from the start pose to the pressing height, and level
    hold_time: float = 0.5  # s before the strokes
    stroke_length: float = 0.15  # m, as the kpam2 wiping agent
    stroke_rate: float = 1.0  # rad/s
    strokes: int = 1


class OpenLoopWipingAgent(AgentBase):
    """The open-loop wiping baseline of paper Sec. V-C: it replays a ``p_front`` trajectory planned once,
    at the start, and never looks at the sensors again: down onto the perceived edge and surface, level,
    then strokes along the perceived edge's heading. The plan uses the board's keypoint as kPAM (1.0) does,
    as a point with a heading. Its twist is the plan's derivative, fed to the joint servo (eq. 2, as the
    peg-hole agents): no force feedback and no press, so "if the perception is off vertically, the eraser
    either does not touch the board or pushes into it" (the paper). With ``soft_press`` the plan is
    ``press_depth`` lower and runs on the task's keypoint impedance (pure impedance, no wrench commanded)."""

    name = "open_loop"

    def __init__(self, config: OpenLoopWipingConfig):
        super().__init__(config)
        self.actuation = None if config.soft_press else "twist"

    def reset(self, obs: KeypointObservation) -> None:
        c = self.config
        center = obs["p_center"]
        edge = obs["p_board_edge"].position
        offset = center.position - obs["p_front"].position  # p_front on the edge: p_center this far inside
        depth = c.press_depth if c.soft_press else 0.0
        target = np.array([center.position[0], edge[1] + offset[1], edge[2] - depth])  # level: p_front as high as p_center
        self.v_descend = (target - center.position) / c.descend_time
        # Level: the felt's z up, its x kept on the heading it has (no rotation about the vertical).
        self.w_descend = se3.so3_log(self._level(center.rotation) @ center.rotation.T) / c.descend_time
        self.t_strokes = c.descend_time + c.hold_time

    @staticmethod
    def _level(R: np.ndarray) -> np.ndarray:
        x = np.array([R[0, 0], R[1, 0], 0.0])
        x /= np.linalg.norm(x)
        return np.column_stack([x, np.cross([0.0, 0.0, 1.0], x), [0.0, 0.0, 1.0]])

    def act(self, obs: KeypointObservation) -> AgentOutput:
        c = self.config
        t = obs.t
        if t < c.descend_time:
            return AgentOutput(np.concatenate([self.v_descend, self.w_descend]), "descend")
        if t < self.t_strokes:
            return AgentOutput(np.zeros(6), "hold")
        s = t - self.t_strokes
        if s >= c.strokes * 2 * np.pi / c.stroke_rate:
            return AgentOutput(np.zeros(6), "done", done=True)
        vx = c.stroke_length / 2 * c.stroke_rate * np.cos(c.stroke_rate * s)
        return AgentOutput(np.array([vx, 0.0, 0.0, 0.0, 0.0, 0.0]), "wipe")


@register_agent("open_loop", OpenLoopWipingConfig, tasks=("wiping",))
def _make_wiping(config: OpenLoopWipingConfig, spec: str) -> OpenLoopWipingAgent:
    return OpenLoopWipingAgent(config)


@dataclass(frozen=True)
class OpenLoopPlaceConfig:
    rate_hz: float = 100.0
    place_time: float = 1.5  # s from the start pose onto the perceived target


class OpenLoopPlaceAgent(AgentBase):
    """kPAM's own place (1.0, kinematic): ``p_bottom`` moved onto the perceived ``p_target`` in a straight
    line planned once at the start, then released wherever that is, whatever the sensors say."""

    name = "open_loop"

    def reset(self, obs: KeypointObservation) -> None:
        bottom, target = obs["p_bottom"], obs["p_target"]
        T = self.config.place_time
        self.twist = np.concatenate([(target.position - bottom.position) / T,
                                     se3.so3_log(target.rotation @ bottom.rotation.T) / T])

    def act(self, obs: KeypointObservation) -> AgentOutput:
        if obs.t >= self.config.place_time:
            return AgentOutput(np.zeros(6), "placed", done=True)
        return AgentOutput(self.twist, "place")


@register_agent("open_loop", OpenLoopPlaceConfig, tasks=("place",))
def _make_place(config: OpenLoopPlaceConfig, spec: str) -> OpenLoopPlaceAgent:
    return OpenLoopPlaceAgent(config)
