"""The kPAM 2.0 wiping agent (paper Sec. V-A): a linear feedback controller that tracks a normal force at
``p_center`` and a position in the board plane, ``p_front`` on the board's edge.

Input: ``p_center``, ``p_front`` (tracked), ``p_board_edge`` (perceived once) and the virtual-sensor
wrench at ``p_center``, in the upright nominal frame. Output: the twist of ``p_center`` and the wrench it
is to apply there (along its z: the felt normal), for the torque interface (eq. 3).

Phases: ``touch`` (down along the felt normal at ``approach_speed``, at ``touch_speed`` from ``slow_above``
the perceived board, until the felt feels ``contact_force``),
``settle`` (press ``force``, hold still, until the force is within ``settle_tolerance`` for ``settle_time``),
``wipe`` (strokes along the edge: p_center's x in the board frame runs ``stroke_length / 2 * sin(w t)``
for ``strokes`` periods, p_front held on the edge), then done. Throughout the felt's target rotation is
the perceived board's, turned by the contact torque about the felt's tangents so the felt lies flat on
the true board (a rotational admittance), and the normal force is a feed-forward plus the integral of
its error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase, register_agent


@dataclass(frozen=True)
class Kpam2WipingConfig:
    rate_hz: float = 100.0
    force: float = 10.0  # N along the felt normal (paper)
    force_integral_gain: float = 20.0  # 1/s: N of command per N s of force error
    force_integral_limit: tuple = (-8.0, 15.0)  # N
    force_ramp_time: float = 0.5  # s from the touch to the full force: a felt touching on one edge first is
    # turned flat by the force; at once, its far edge slapped the board (a 1 ms 87-89 N wrist reading)
    approach_speed: float = 0.008  # m/s along the felt normal
    touch_speed: float = 0.003  # m/s within slow_above of the perceived board: a felt landing at 8 mm/s read 62 N
    slow_above: float = 0.015  # m: the perception error (5 mm) and a tilted felt's low corner (4 mm) above it
    contact_force: float = 1.0  # N (filtered): the felt touches
    settle_tolerance: float = 1.0  # N
    settle_time: float = 0.3  # s within the tolerance before the strokes
    settle_max_time: float = 3.0  # s: the strokes start anyway
    edge_inset: float = 0.0  # m: p_front runs this far inside the perceived edge (negative: outside it)
    stroke_length: float = 0.15  # m, end to end, of p_center along the edge
    stroke_rate: float = 1.0  # rad/s of the stroke's sine: peak speed stroke_length / 2 * rate
    strokes: int = 1  # periods (there and back)
    position_gain: float = 5.0  # 1/s, in the board plane
    rotation_gain: float = 3.0  # 1/s
    conform_rate: float = 1.0  # rad/s per N m of contact torque about the felt's tangents
    filter_time: float = 0.02  # s, low-pass on the wrench
    max_speed: float = 0.1  # m/s
    max_rot_speed: float = 0.5  # rad/s


class Kpam2WipingAgent(AgentBase):
    name = "kpam2"

    def reset(self, obs: KeypointObservation) -> None:
        self.phase, self.phase_start = "touch", obs.t
        self.w_filtered = np.zeros(6)
        self.integral = 0.0
        self.t_touch: float | None = None
        self.settled_since: float | None = None
        self.T_board = obs["p_board_edge"].T  # nominal frame
        self.R_target = obs["p_board_edge"].rotation.copy()  # felt flat on the perceived board
        self.x_hold = self._in_board(obs["p_center"].position)[0]

    def _in_board(self, p: np.ndarray) -> np.ndarray:
        return self.T_board[:3, :3].T @ (p - self.T_board[:3, 3])

    def _set(self, phase: str, obs: KeypointObservation) -> None:
        self.phase, self.phase_start = phase, obs.t

    def act(self, obs: KeypointObservation) -> AgentOutput:
        c = self.config
        alpha = min(1.0, 1.0 / (c.rate_hz * c.filter_time))
        self.w_filtered += alpha * (obs.wrench - self.w_filtered)
        R = obs["p_center"].rotation
        pressing = float(R[:, 2] @ self.w_filtered[:3])  # the board pushes the felt along its z
        if self.phase == "touch" and pressing > c.contact_force:
            self._set("settle", obs)
            self.t_touch = obs.t
        elif self.phase == "settle" and self._settled(obs, pressing):
            self._set("wipe", obs)
            self.x_hold = self._in_board(obs["p_center"].position)[0]
        elif self.phase == "wipe" and obs.t - self.phase_start >= c.strokes * 2 * np.pi / c.stroke_rate:
            return AgentOutput(np.zeros(6), "done", done=True, wrench=self._wrench(R, pressing, obs.t))
        x, vx = self.x_hold, 0.0
        if self.phase == "wipe":
            s = obs.t - self.phase_start
            x = self.x_hold + c.stroke_length / 2 * np.sin(c.stroke_rate * s)
            vx = c.stroke_length / 2 * c.stroke_rate * np.cos(c.stroke_rate * s)
        twist = np.concatenate([self._plane_twist(obs, x, vx), self._rotation_twist(R)])
        if self.phase == "touch":
            height = self._in_board(obs["p_center"].position)[2]
            twist[:3] -= R[:, 2] * (c.touch_speed if height < c.slow_above else c.approach_speed)
            return AgentOutput(twist, self.phase, wrench=np.zeros(6))
        return AgentOutput(twist, self.phase, wrench=self._wrench(R, pressing, obs.t))

    def _settled(self, obs: KeypointObservation, pressing: float) -> bool:
        c = self.config
        if abs(pressing - c.force) > c.settle_tolerance or obs.t - self.t_touch < c.force_ramp_time:
            self.settled_since = None
        elif self.settled_since is None:
            self.settled_since = obs.t
        held = self.settled_since is not None and obs.t - self.settled_since >= c.settle_time
        return held or obs.t - self.phase_start >= c.settle_max_time

    def _wrench(self, R: np.ndarray, pressing: float, t: float) -> np.ndarray:
        """The force the felt is to apply, into the board along its normal: feed-forward plus integral,
        towards a target that ramps up from the touch."""
        c = self.config
        ramp = min(1.0, (t - self.t_touch) / c.force_ramp_time) if c.force_ramp_time > 0 else 1.0
        target = c.contact_force + (c.force - c.contact_force) * ramp
        self.integral = float(np.clip(self.integral + c.force_integral_gain * (target - pressing) / c.rate_hz,
                                      *c.force_integral_limit))
        return np.concatenate([-R[:, 2] * (target + self.integral), np.zeros(3)])

    def _plane_twist(self, obs: KeypointObservation, x: float, vx: float) -> np.ndarray:
        """p_center to ``x`` along the edge and p_front onto the edge, in the board plane (nominal axes)."""
        c = self.config
        center, front = self._in_board(obs["p_center"].position), self._in_board(obs["p_front"].position)
        err = np.array([x - center[0], c.edge_inset - front[1], 0.0])
        v_board = c.position_gain * err + np.array([vx, 0.0, 0.0])
        v = self.T_board[:3, :3] @ v_board
        n = float(np.linalg.norm(v))
        return v if n <= c.max_speed else v * (c.max_speed / n)

    def _rotation_twist(self, R: np.ndarray) -> np.ndarray:
        c = self.config
        if self.phase != "touch":  # in contact: the contact torque about the felt's tangents flattens it
            torque = self.w_filtered[3:]
            tangent = torque - R[:, 2] * (R[:, 2] @ torque)
            self.R_target = se3.so3_exp(c.conform_rate * tangent / c.rate_hz) @ self.R_target
        w = c.rotation_gain * se3.so3_log(self.R_target @ R.T)
        n = float(np.linalg.norm(w))
        return w if n <= c.max_rot_speed else w * (c.max_rot_speed / n)


@register_agent("kpam2", Kpam2WipingConfig, tasks=("wiping",))
def _make(config: Kpam2WipingConfig, spec: str) -> Kpam2WipingAgent:
    return Kpam2WipingAgent(config)
