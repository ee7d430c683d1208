"""The kPAM 2.0 peg-hole agent (paper Sec. V-A), entirely in keypoint space.

Input: ``p_peg_end``, ``p_hole_top`` and the virtual-sensor wrench at ``p_peg_end``, all in the
nominal frame (the initial perceived ``p_hole_top``). Output: the twist of ``p_peg_end``.
It follows the peg-hole framework of Tang et al. (2015, Fig. 7): a search on contact, then insertion
under compliance, with periodic switching between closed-loop (compliant) and feed-forward motion.
The same code runs for every category and instance; it never sees the peg's size.

Strategy, each step a phase:
1. ``approach``: tilt the peg so its lowest point (a corner, or the rim of a round peg) points along
   ``d`` in the hole's plane, and go above a spot well outside the believed opening, on the +d side.
2. ``touch``: guarded descent until the filtered contact force passes ``touch_force``, slow near the
   surface (the first touch all the way from its approach).
3. ``measure``: press, free sideways, and read where the contact is from the wrench at the keypoint
   (tau = r x f): that is the lowest point relative to p_peg_end. It absorbs the peg's own
   perception error, since the keypoint is tracked with that same error. Then lift, tilt the other
   way (-d) and measure again: the end of a peg is centrally symmetric, so the two lowest points lie
   symmetric about its centre, and every compliance from then on acts about that centre instead of
   about the keypoint, which is off by the perception error.
   ``flush``: lift, turn upright as perceived and press the end on the top, its tilt turning with the contact
   torque about that centre until the end lies flat. That pose stands the peg square to the top, the hole's
   axis, and is "upright" from then on: it absorbs the grasp's tilt, which the tracked keypoint cannot see,
   and the hole detection's.
4. ``slide``: drag the peg along -d through the believed centre, pressing lightly, the lowest point
   trailing (pushed ahead, a tilted peg wedges under friction). When the lowest point crosses into the
   opening the peg dips (a drop within a short window, so a slow drift of the tracked keypoint is no
   dip), or, in a narrow one, catches the far edge and tips up: that is the hole. Crossing without a
   dip means the line missed the opening: ``approach`` again on the next parallel line.
5. ``sink``: press straight down for a moment, so a lowest point just over the rim slides into the
   opening far enough to catch on its wall.
   ``center``: a dip still shallow after the sink is the lowest point at the side of the opening, the
   end held up by the surface beside it (a round peg's rim on a line 2-4 mm off the hole's middle). The
   depth grows towards the middle and falls away from it, so step across the line (along n), first the way
   the opening's edge pushed the peg while it sank (towards the middle), then the other, while the peg sinks
   deeper; lock at the deepest step.
   ``lock``: push back along +d and down under force control: the lowest point, now below the rim,
   settles into the hole's corner (or against a round wall), the yaw turning with the contact's yaw torque
   so that an edge sliding along a wall lies flat on it. If it rises instead, it is riding up a
   chamfer: from then on the push is as hard down as sideways (45 degrees), which no friction lets
   ride up a 45-degree chamfer; settled means the walls push back as asked. Pushed
   5 mm along the surface without going down, it was not the hole: ``approach`` the next line; unless the
   push was turned across the line, as a round opening's wall turns it towards the axis: then the opening
   is there, and the line through where the lowest point now stands is searched once.
6. ``straighten``: rotate upright about the contact point, still pushing into the corner.
7. ``insert``: push down under compliance in every other direction (translation and rotation, about
   the tip centre), no faster than ``insert_speed``, the lateral anchor circling by a tenth of a
   millimetre and following the peg (a chamfer carries it to the bore), with periodic feed-forward
   pushes; the held yaw turns on with the contact's yaw torque, which a spring alone only yields to part of
   the way (a square peg's yaw must be within about clearance / side). A peg that stands on the rim
   (not 1 mm down in 3 s) is within a millimetre or two of the bore: the same line is searched again
   once, from just outside where it stands, before the next line.
   ``probe``: ``probe_depth`` into the bore, press the peg against the wall along +d, then along -d, and
   read the play between them: a wide bore is inserted on faster (up to ``insert_fast_speed``).
Every press (touch, measure, slide, sink, insert) holds the arm up when its support gives way: the arm's
joint servo, its reference run ahead while pressed, would spring after it and land hard.
The settings, by phase: ``policies.agents.kpam2_peg_hole_config.Kpam2Config``.
"""

from __future__ import annotations

import numpy as np

from kpam2_data import se3
from kpam2_data.small_linalg import norm
from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase
from policies.agents.kpam2_peg_hole_config import Kpam2Config


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(norm(v))
    return v if n <= limit else v * (limit / n)


class Kpam2Agent(AgentBase):
    name = "kpam2"

    def __init__(self, config: Kpam2Config):
        super().__init__(config)
        a = np.deg2rad(config.corner_direction_deg)
        self.d = np.array([np.cos(a), np.sin(a), 0.0])  # lowest-point direction
        self.n = np.array([-self.d[1], self.d[0], 0.0])  # across the search lines
        self.u = np.cross([0.0, 0.0, 1.0], self.d)  # tilt axis: rotating +tilt about it lowers the d side
        self._set_upright(np.eye(3))  # as perceived, until the flush

    # --- interface --------------------------------------------------------------------------------
    def reset(self, obs: KeypointObservation) -> None:
        self.phase = "approach"
        self.phase_start = obs.t
        self.f_filtered = np.zeros(6)
        self.fz_raw = 0.0
        self.r_contact = None  # lowest point relative to p_peg_end (nominal axes)
        self.r_back = None  # the lowest point with the peg tilted the other way (nominal axes)
        self.c_tip = np.zeros(3)  # centre of the peg's end relative to p_peg_end, in the keypoint frame
        self._set_upright(np.eye(3))
        self.flushed = False
        self.R_hold = np.eye(3)
        self.R_insert0 = np.eye(3)
        self.z_contact = None  # keypoint height at the last touch tilted towards +d (the search's tilt)
        self.z_contact_back = None  # the same, tilted towards -d (the second measure)
        self.pass_index = 0
        self.samples: list[np.ndarray] = []
        self.tilt = np.deg2rad(self.config.tilt_deg)
        self.last_t = obs.t
        self.z_history: list[tuple[float, float]] = []
        self.vz = 0.0
        self.hopping = False
        self.hop_target = None
        self.lock_anchor = None
        self.wall_yaw = 0.0  # rad, turned with the contact's yaw torque against the hole's walls (lock, straighten)
        self.lock_start = None
        self.dip_surface_z = 0.0
        self.line_override = None  # the start of a retried line, instead of line pass_index
        self.retried = False
        self.supported_z: list[tuple[float, float]] = []  # (t, z) of this slide's ticks pressed on the surface
        self.center_origin = None
        self.center_offset = 0.0  # m along n from center_origin, of the step being read
        self.center_best = (np.inf, 0.0)  # (keypoint height, offset) of the deepest step so far
        self.center_flipped = False
        self.center_done = False
        self.lock_low_z = np.inf
        self.on_chamfer = False
        self.lock_still_since = obs.t
        self.insert_anchor = None
        self.insert_z0 = 0.0
        self.insert_speed_now = None  # m/s, from the play once measured
        self.insert_play = None  # m, the play the probe read
        self.probe_start = None
        self.probe_walls: list[float] = []  # positions along d where the walls stopped the peg (+d, then -d)
        self.probe_hit_t = None

    def act(self, obs: KeypointObservation) -> AgentOutput:
        c = self.config
        dt = max(obs.t - self.last_t, 1.0 / self.rate_hz)
        self.last_t = obs.t
        alpha = dt / (c.filter_time + dt)
        self.f_filtered = self.f_filtered + alpha * (obs.wrench - self.f_filtered)
        self.fz_raw = float(obs.wrench[2])
        # The keypoint's recent heights: the slide's dip and the presses' descent speed are read from them.
        keep = max(c.overrun_window, c.dip_window)
        self.z_history = [(t, z) for t, z in self.z_history if obs.t - t <= keep] + [(obs.t, float(obs["p_peg_end"].position[2]))]
        # Descent speed over a few ticks: differenced per tick, joint-encoder noise alone reads ~3 mm/s.
        t0, z0 = next((t, z) for t, z in self.z_history if obs.t - t <= c.overrun_window)
        t1, z1 = self.z_history[-1]
        self.vz = (z1 - z0) / (t1 - t0) if t1 > t0 else 0.0
        twist = getattr(self, f"_{self.phase}")(obs)
        twist[:3] = _clip_norm(twist[:3], c.approach_max_speed if self.phase == "approach" else c.max_speed)
        twist[3:] = _clip_norm(twist[3:], c.max_rot_speed)
        return AgentOutput(twist, self.phase)

    # --- helpers ----------------------------------------------------------------------------------
    def _goto(self, phase: str, obs: KeypointObservation) -> None:
        self.phase, self.phase_start = phase, obs.t
        self.samples = []

    def _next_pass(self, obs) -> None:
        """This line found no hole (or lost it): approach the next parallel line."""
        self.pass_index = (self.pass_index + 1) % self.config.max_passes
        self.line_override, self.retried = None, False
        self._goto("approach", obs)

    def _retry_line(self, obs) -> None:
        """Slide again through where the peg stands, from ``retry_back`` outside it along +d."""
        self.line_override = self._lowest_point(obs) * [1.0, 1.0, 0.0] + self.config.retry_back * self.d
        self.retried = True
        self._goto("approach", obs)

    def _set_upright(self, R_up: np.ndarray) -> None:
        """The keypoint's rotation (nominal axes) at which the peg stands square to the fixture's top, and
        the search's tilts about it."""
        tilt = np.deg2rad(self.config.tilt_deg)
        self.R_up = R_up
        self.R_tilt = se3.so3_exp(self.u * tilt) @ R_up
        self.R_tilt_back = se3.so3_exp(-self.u * tilt) @ R_up  # lowest point on the -d side
        self.R_search = self.R_tilt

    def _elapsed(self, obs) -> float:
        return obs.t - self.phase_start

    def _servo(self, obs, p_target, R_target, gain: float | None = None, rotation_gain: float | None = None) -> np.ndarray:
        c = self.config
        v = (gain or c.position_gain) * (p_target - obs["p_peg_end"].position)
        w = (rotation_gain or c.rotation_gain) * se3.so3_log(R_target @ obs["p_peg_end"].rotation.T)
        return np.concatenate([v, w])

    def _lowest_point(self, obs) -> np.ndarray:
        return obs["p_peg_end"].position + self.r_contact

    def _reach(self) -> float:
        """How far from the believed centre (along d) the lowest point must go to be surely outside."""
        return abs(float(self.r_contact @ self.d)) + self.config.expected_error

    def _line_start(self) -> np.ndarray:
        """Where the lowest point begins a slide: outside the opening on the +d side, on line k."""
        if self.line_override is not None:
            return self.line_override
        k = self.pass_index
        offset = self.config.pass_spacing * ((k + 1) // 2) * (1 if k % 2 else -1) if k else 0.0
        return self._reach() * self.d + offset * self.n

    def _press_z(self, force: float, max_descent: float | None = None) -> float:
        """Vertical speed that presses with ``force``, descending no faster than ``max_descent``
        (default the slow touch speed): a corner that drops into the opening loses its contact force,
        and an uncapped admittance sent it down at 12 mm/s into a 100 N landing."""
        c = self.config
        max_descent = max_descent or c.touch_slow_speed
        if self._support_lost(force, max_descent):
            # The support just went (a corner off the rim, a brick past its chamfer's foot): the arm's servo,
            # its reference run ahead while pressed, springs after it at 6-20 mm/s and lands with 100-700 N.
            # Hold it up instead, while it falls faster than it may descend.
            return c.touch_slow_speed
        return max(c.admittance * (self.f_filtered[2] - force), -max_descent)

    def _support_lost(self, force: float, max_descent: float) -> bool:
        """A press of ``force`` has just lost what held it up, or falls faster than it may descend."""
        c = self.config
        return self.fz_raw < c.catch_fraction * force < self.f_filtered[2] or self.vz < -c.overrun_factor * max_descent

    # --- phases -----------------------------------------------------------------------------------
    def _approach_target(self) -> np.ndarray:
        """Above the measures' and the flush's spot, then above the start of the next line."""
        c = self.config
        target = c.touch_distance * self.d if not self.flushed else self._line_start() - self.r_contact
        # Off the surface where the last touch was, before turning (upright from the second measure).
        z_last = self.z_contact_back if self._flush_next() else self.z_contact
        return target + np.array([0.0, 0.0, c.approach_height if z_last is None else z_last + c.reapproach_height])

    def _approach(self, obs):
        c = self.config
        target = self._approach_target()
        twist = self._servo(obs, target, self.R_search, c.approach_gain, c.approach_rotation_gain)
        if obs["p_peg_end"].position[2] < target[2] - 0.001:
            # Off the surface first: dragged sideways at speed, the lowest point struck edges, and a plug
            # turned towards the tilt while its end was still in the port's mouth levered on it (67 N).
            twist[:2] = 0.0
            twist[3:] = 0.0
        # Close (0.3 mm: the servo then moves at about 2 mm/s), or the touch starts with the approach's
        # speed and lands at 10 mm/s whatever it commands.
        if norm(target - obs["p_peg_end"].position) < c.approach_tolerance and norm(twist[3:]) < c.approach_rotation_gain * 0.01:
            self._goto("touch", obs)
        return twist

    def _flush_next(self) -> bool:
        """Both measures are done and the flush is not: the next touch is the flush's."""
        return self.r_back is not None and not self.flushed

    def _upright_touch_z(self) -> float:
        """Where the keypoint will be when the upright end touches where the tilted ones did: the mean of the
        two tilted touches less the drop of their lowest points, half the end's width along d times the sine of
        the tilt. In the mean both the keypoint's offset from the end's centre and the grasp's own tilt cancel
        to first order."""
        half = abs(float((self.r_contact - self.r_back) @ self.d)) / 2.0
        return (self.z_contact + self.z_contact_back) / 2.0 - half * np.sin(np.deg2rad(self.config.tilt_deg))

    def _touch(self, obs):
        c = self.config
        twist = self._servo(obs, obs["p_peg_end"].position, self.R_search)
        # The keypoint's height at touch-down depends on the tilt: tilted the other way, the lowest point is
        # the opposite one, and the keypoint, off the end's centre by its perception error, lands up to
        # 2 e sin(tilt) higher or lower (1.3 mm lower read as 60-76 N landings at the slide's first touch).
        back = self.r_contact is not None and self.r_back is None
        flush = self._flush_next()
        z_last = self._upright_touch_z() if flush else self.z_contact_back if back else self.z_contact
        # A first touch (either tilt) descends slowly all the way from its approach.
        slow_below = z_last + c.slow_above if z_last is not None else np.inf
        twist[2] = -(c.touch_slow_speed if obs["p_peg_end"].position[2] < slow_below else c.touch_speed)
        if self.f_filtered[2] > c.touch_force and flush:
            self._goto("flush", obs)
        elif self.f_filtered[2] > c.touch_force:
            if back:
                self.z_contact_back = float(obs["p_peg_end"].position[2])
            elif not self.hopping:
                self.z_contact = float(obs["p_peg_end"].position[2])
            self.hopping = False
            self.supported_z = []
            self._goto("measure" if self.r_back is None else "slide", obs)
        return twist

    def _measure(self, obs):
        """Read where the lowest point is (tau = r x f), tilted towards +d, then towards -d. A peg's end is
        centrally symmetric (square, rectangle, disc), so the two lowest points lie symmetric about its
        centre: their midpoint is the true centre of the end relative to the tracked keypoint, which
        carries the peg's perception error. Compliance acts about that centre (``_tip_wrench``)."""
        c = self.config
        twist = self._servo(obs, obs["p_peg_end"].position, self.R_search)
        # Sideways free: a lateral force below the keypoint (by an unknown height) would bias r.
        twist[:2] = c.admittance * self.f_filtered[:2]
        twist[2] = self._press_z(c.measure_force)
        if self._elapsed(obs) > 0.2:
            self.samples.append(obs.wrench.copy())
        if self._elapsed(obs) > c.measure_time:
            f = np.mean(self.samples, axis=0)
            fz = max(f[2], 1e-3)
            r = np.array([-f[4] / fz, f[3] / fz, 0.0])
            if self.r_contact is None:  # lift, tilt the other way, touch again
                self.r_contact, self.R_search = r, self.R_tilt_back
            else:
                self.r_back = r
                self.c_tip = (self.r_contact + self.r_back) / 2.0  # upright: nominal axes = keypoint axes
                self.R_search = self.R_up
            self._goto("approach", obs)
        return twist

    def _flush(self, obs):
        """Press the end on the fixture's top, sideways free, its tilt turning with the contact torque about
        the end's centre: on an edge that torque is the press times half the end's width, and it vanishes
        once the end lies flat. The mean rotation of the last ``flush_average_time`` is upright."""
        c = self.config
        twist = self._servo(obs, obs["p_peg_end"].position, self.R_up)  # holds the yaw
        twist[:2] = c.admittance * self.f_filtered[:2]
        twist[2] = self._press_z(c.measure_force)
        twist[3:5] = _clip_norm(c.flush_rate * self._tip_wrench(obs)[3:5], c.flush_max_rot_speed)
        if self._elapsed(obs) > c.flush_time - c.flush_average_time:
            self.samples.append(se3.so3_log(obs["p_peg_end"].rotation))
        if self._elapsed(obs) > c.flush_time:
            w = np.mean(self.samples, axis=0) * [1.0, 1.0, 0.0]
            self._set_upright(se3.so3_exp(_clip_norm(w, np.deg2rad(c.flush_max_deg))))
            self.flushed = True
            self._goto("approach", obs)
        return twist

    def _slide(self, obs):
        c = self.config
        low = self._lowest_point(obs)
        start = self._line_start()
        twist = self._servo(obs, obs["p_peg_end"].position, self.R_tilt)
        twist[:3] = -c.slide_speed * self.d + c.position_gain * float((start - low) @ self.n) * self.n
        if self._support_lost(c.press_force, c.touch_slow_speed):
            # The lowest point is over the opening: dragged on as it drops, it struck a narrow port's far
            # wall at 10 mm/s (56-68 N).
            twist[:2] = 0.0
        twist[2] = self._press_z(c.press_force)
        resisting = float(self.f_filtered[:3] @ self.d)
        z = float(obs["p_peg_end"].position[2])
        # Against the highest supported point of this slide's last dip_window: the touch's landing can
        # bounce the peg 0.1 mm off the surface (a one-tick 24 N), and its return is no dip.
        if self.f_filtered[2] > c.catch_fraction * c.press_force:
            self.supported_z = [(t, zz) for t, zz in self.supported_z if obs.t - t <= c.dip_window] + [(obs.t, z)]
        dipped = bool(self.supported_z) and z < max(zz for _, zz in self.supported_z) - c.dip_depth
        if (dipped or z > self.z_contact + c.catch_rise) and self._elapsed(obs) > 0.1:
            # Dipped into the opening, or (a narrow one) caught its far edge and tipped up over it.
            self.lock_start = obs["p_peg_end"].position[:2].copy()
            self.dip_surface_z = z + c.dip_depth if dipped else -np.inf
            self.lock_low_z, self.on_chamfer, self.wall_yaw = np.inf, False, 0.0
            self._goto("sink", obs)
        elif resisting > c.stall_force and self._elapsed(obs) > 0.2:
            # Caught on the surface itself (an edge in the fixture's top, debris): hop over it.
            self.hopping = True
            self.hop_target = obs["p_peg_end"].position - c.hop_length * self.d + [0.0, 0.0, c.hop_height]
            self._goto("hop", obs)
        elif float(low @ self.d) < -self._reach():
            self._next_pass(obs)
        return twist

    def _hop(self, obs):
        twist = self._servo(obs, self.hop_target, self.R_tilt)
        if norm(self.hop_target - obs["p_peg_end"].position) < 2e-4:
            self._goto("touch", obs)
        return twist

    def _corner_force(self) -> np.ndarray:
        """The contact force wanted from the hole's corner: along -d (the peg pushes along +d), pressing
        lightly; on a chamfer, as much down as sideways."""
        c = self.config
        lateral, down = (c.chamfer_push, c.chamfer_push) if self.on_chamfer else (c.lock_force, c.lock_down_force)
        return np.concatenate([-lateral * self.d[:2], [down]])

    def _corner_push(self, obs) -> np.ndarray:
        c = self.config
        return _clip_norm(c.admittance * (self.f_filtered[:3] - self._corner_force()), c.push_speed)

    def _tip_wrench(self, obs) -> np.ndarray:
        """The filtered contact wrench about the measured centre of the peg's end instead of the tracked
        keypoint: about a point 5 mm off, a 6 N push alone reads as 0.03 N m and the compliance turns
        the peg by a fraction of a degree, more than a 0.05 mm clearance allows."""
        return np.concatenate([self.f_filtered[:3], self._torque_about(obs["p_peg_end"].rotation @ self.c_tip)])

    def _torque_about(self, r: np.ndarray) -> np.ndarray:
        """The filtered contact torque about the point ``r`` from the keypoint (nominal axes)."""
        f = self.f_filtered
        return f[3:] - se3.cross(r, f[:3])

    def _compliant_servo(self, obs, R_nominal: np.ndarray) -> np.ndarray:
        """Hold a rotation, yielding to the contact torque like a spring (bounded: the peg cannot walk
        itself into a jam), translation left to the caller."""
        R_target = se3.so3_exp(self.config.rot_compliance * self._tip_wrench(obs)[3:]) @ R_nominal
        return self._servo(obs, obs["p_peg_end"].position, R_target)

    def _sink(self, obs):
        """A dip of a tenth of a millimetre is the lowest point just over the rim: pressed straight down it
        slides off the rim's edge into the opening, deep enough for the corner push to catch on the wall."""
        c = self.config
        twist = self._servo(obs, obs["p_peg_end"].position, self.R_tilt)
        twist[:2] = 0.0
        twist[2] = self._press_z(c.press_force)
        self.samples.append(float(self.f_filtered[:2] @ self.n[:2]))
        if self._elapsed(obs) > c.sink_time:
            shallow = float(obs["p_peg_end"].position[2]) > self.dip_surface_z - c.center_below
            if shallow:
                f_across = float(np.mean(self.samples))
                first = float(np.sign(f_across)) if abs(f_across) >= c.center_force_min else 1.0
                self.center_origin = obs["p_peg_end"].position[:2].copy()
                self.center_offset, self.center_flipped, self.center_done = first * c.center_step, False, False
                self.center_best = (float(obs["p_peg_end"].position[2]), 0.0)
            self._goto("center" if shallow else "lock", obs)
        return twist

    def _center(self, obs):
        c = self.config
        target = self.center_origin + self.center_offset * self.n[:2]
        twist = self._servo(obs, obs["p_peg_end"].position, self.R_tilt)
        twist[:2] = _clip_norm(c.position_gain * (target - obs["p_peg_end"].position[:2]), c.push_speed)
        twist[2] = self._press_z(c.press_force)
        z = float(obs["p_peg_end"].position[2])
        if z < self.dip_surface_z - c.lock_min_descent:  # caught deep in the opening
            self._end_center(obs)
        elif ((norm(target - obs["p_peg_end"].position[:2]) < c.center_reach and self._elapsed(obs) > c.center_dwell)
              or self._elapsed(obs) > c.center_step_time):
            if self.center_done:
                self._end_center(obs)
            elif z < self.center_best[0] - c.center_gain:
                self.center_best = (z, self.center_offset)
                self._center_step(obs, self.center_offset + np.sign(self.center_offset) * c.center_step)
            elif not self.center_flipped and self.center_best[1] == 0.0:
                # the first step was not deeper (a deeper one would be the best): the other side
                self.center_flipped = True
                self._center_step(obs, -np.sign(self.center_offset) * c.center_step)
            else:  # back to the deepest step, then lock there
                self.center_done = True
                self._center_step(obs, self.center_best[1])
        return twist

    def _center_step(self, obs, offset: float) -> None:
        if abs(offset) > self.config.center_max_steps * self.config.center_step:
            self.center_done, offset = True, self.center_best[1]
        self.center_offset = offset
        self.phase_start = obs.t

    def _end_center(self, obs) -> None:
        self.lock_start = obs["p_peg_end"].position[:2].copy()
        self._goto("lock", obs)

    def _slid_off(self, obs) -> bool:
        """The corner push has carried the peg across the surface without it going down: the dip was
        not the hole. Search on."""
        c = self.config
        moved = obs["p_peg_end"].position[:2] - self.lock_start
        descended = obs["p_peg_end"].position[2] < self.z_contact - c.lock_min_descent
        if norm(moved) <= c.lock_max_travel or descended:
            return False
        self.lock_anchor = None
        self.tilt = np.deg2rad(self.config.tilt_deg)
        if abs(float(moved @ self.n[:2])) > c.lock_wall_turn and not self.retried:
            self._retry_line(obs)  # a wall turned it: the opening is there, nearer its axis
        else:
            self._next_pass(obs)
        return True

    def _wall_yaw(self, obs) -> np.ndarray:
        """The yaw turned on, while the corner is pushed along a wall into the hole's corner and straightened
        there, with the yaw torque about the lowest point: what its own contact does not explain. A square peg
        yawed towards the wall its corner slides along wedges its edge on that wall's rim and stops short of
        the corner, its far side on the top (dev squares 0.5-0.7 degrees off: on the rim three times in a row, a
        spring yielding a third of a degree); the edge's push on the rim turns it flat on the wall. About the
        end's centre instead, a rectangle's corner alone reads a torque (the push along d does not pass through
        its centre), and USB plugs were turned a degree off in their ports."""
        c = self.config
        yaw = self.wall_yaw + c.wall_align_rate * float(self._torque_about(self.r_contact)[2]) / self.rate_hz
        self.wall_yaw = float(np.clip(yaw, -np.deg2rad(c.insert_align_max_deg), np.deg2rad(c.insert_align_max_deg)))
        return se3.so3_exp(np.array([0.0, 0.0, self.wall_yaw]))

    def _lock(self, obs):
        c = self.config
        twist = self._compliant_servo(obs, self._wall_yaw(obs) @ self.R_tilt)
        twist[:3] = self._corner_push(obs)
        z = float(obs["p_peg_end"].position[2])
        self.lock_low_z = min(self.lock_low_z, z)
        if z > self.lock_low_z + c.climb_rise and not self.on_chamfer:
            self.on_chamfer = True
            self.lock_anchor = None
        if self._slid_off(obs):
            return twist
        # Settled once the keypoint has stopped with the walls pushing back as asked: the lowest point
        # sits in the hole's corner (stopped short of that force, friction holds it: push on).
        p = obs["p_peg_end"].position[:2]
        pushed_back = norm(self.f_filtered[:2] - self._corner_force()[:2]) < c.lock_force_tolerance
        if self.lock_anchor is None or norm(p - self.lock_anchor) > c.lock_still_distance or not pushed_back:
            self.lock_anchor, self.lock_still_since = p.copy(), obs.t
        if obs.t - self.lock_still_since > c.lock_time or self._elapsed(obs) > c.lock_max_time:
            self.lock_anchor = None
            self._goto("straighten", obs)
        return twist

    def _straighten(self, obs):
        c = self.config
        self.tilt = max(0.0, np.deg2rad(c.tilt_deg) - np.deg2rad(c.straighten_rate_deg) * self._elapsed(obs))
        R_target = self._wall_yaw(obs) @ se3.so3_exp(self.u * self.tilt) @ self.R_up
        twist = self._compliant_servo(obs, R_target)
        # Rotate about the contact point, so the lowest point stays where it is. The push into the corner
        # descends slowly: pushed down at 4-5 mm/s while still tilted 3-5 degrees, a peg whose corner was
        # already in the bore sank into it and wedged (over 25 N in 18 of 240 trials, up to 65 N).
        push = self._corner_push(obs)
        push[2] = max(push[2], -c.straighten_max_descent)
        twist[:3] = -se3.cross(twist[3:], self.r_contact) + push
        if self._slid_off(obs):
            return twist
        upright = norm(se3.so3_log(obs["p_peg_end"].rotation @ self.R_up.T)[:2]) < np.deg2rad(0.3)
        # A peg the rim keeps from turning fully upright goes on to insert, which searches again if it is stuck.
        settled_time = c.tilt_deg / c.straighten_rate_deg + c.straighten_extra_time
        if self.tilt <= 0.0 and (upright or self._elapsed(obs) > settled_time):
            self.insert_anchor, self.insert_speed_now, self.insert_play = None, None, None
            self._goto("insert", obs)
        return twist

    def _align_yaw(self, obs) -> None:
        """Turn the held orientation's yaw on towards where the contact's yaw torque vanishes: a spring about a
        fixed orientation only yields part of the way. A square brick 0.3 degrees off in yaw (its clearance
        allows 0.18) stood on the bore's edge under a 7 N press for 17 s, the chamfer's 0.02 N m turning the
        spring by a tenth of a degree. Only yaw: the weight's torque has none, and tilt torques are the press's
        own on an edge, about the wrong point (integrated, they left lego 0.4-0.5 degrees tilted in the bore and
        wedging as before)."""
        c = self.config
        yaw = c.insert_align_rate * float(self._tip_wrench(obs)[5]) / self.rate_hz
        turned = se3.so3_log(se3.so3_exp(np.array([0.0, 0.0, yaw])) @ self.R_hold @ self.R_insert0.T)
        self.R_hold = se3.so3_exp(_clip_norm(turned, np.deg2rad(c.insert_align_max_deg))) @ self.R_insert0

    def _held_rotation(self, obs) -> np.ndarray:
        """The angular twist in the bore (insert, probe): yield to the contact torque around ``R_hold``,
        no faster than ``insert_max_rot_speed``."""
        return _clip_norm(self._compliant_servo(obs, self.R_hold)[3:], self.config.insert_max_rot_speed)

    def _insert(self, obs):
        c = self.config
        t = self._elapsed(obs) % c.switch_period
        if self.insert_speed_now is not None and norm(obs.wrench[:3]) > c.insert_fast_max_force:
            self.insert_speed_now = c.insert_speed
        speed = self.insert_speed_now or c.insert_speed
        if self.insert_play is not None:
            past = self.insert_z0 - self.insert_play / np.tan(np.deg2rad(c.insert_tilt_deg)) - float(obs["p_peg_end"].position[2])
            speed = float(np.interp(past, [0.0, c.insert_deep_ramp], [speed, min(speed, c.insert_deep_speed)]))
        if t > c.switch_period - c.feedforward_time:
            # Feed-forward ("indirect") segment: a plain push, no feedback.
            return np.array([0.0, 0.0, -max(c.feedforward_speed, speed), 0.0, 0.0, 0.0])
        twist = np.zeros(6)
        # A peg whose end rests on the edge where chamfer meets bore, a few hundredths of a millimetre
        # too far out, feels only a vertical force: no compliance moves it. The anchor circles the
        # believed centre so the end passes over the bore and drops in.
        phase = 2 * np.pi * c.insert_dither_hz * self._elapsed(obs)
        dither = c.insert_dither * np.array([np.cos(phase) - 1.0, np.sin(phase)])
        if self.insert_anchor is None:
            # Off the walls by a hair: flush against them the peg catches on the edges at the rim.
            self.insert_anchor = obs["p_peg_end"].position[:2] - c.wall_backoff * self.d[:2]
            self.R_hold = obs["p_peg_end"].rotation.copy()
            self.R_insert0 = self.R_hold.copy()
            self.insert_z0 = float(obs["p_peg_end"].position[2])
        else:
            # The anchor follows the peg (less its circle): a chamfer that pushes the peg towards the bore
            # moves it as far as it must. A fixed anchor held a 3 mm-chamfered brick 0.1-0.3 mm off the
            # bore, 2.9 mm deep, its spring against the chamfer's 2-3 N.
            follow = min(1.0, (1.0 / self.rate_hz) / c.insert_anchor_follow_time)
            self.insert_anchor = self.insert_anchor + follow * (obs["p_peg_end"].position[:2] - dither - self.insert_anchor)
        anchor = self.insert_anchor + dither
        lateral = c.position_gain * (anchor - obs["p_peg_end"].position[:2])
        twist[:2] = lateral + c.insert_lateral_admittance * self.f_filtered[:2]
        twist[2] = self._press_z(c.insert_force, speed)
        # Yield to the contact torque about the tip centre around the orientation the insertion began
        # with (straightened against the walls), not the perceived axis, off by the perception's error.
        self._align_yaw(obs)
        twist[3:] = self._held_rotation(obs)
        twist[:2] = _clip_norm(twist[:2], c.insert_max_lateral_speed)
        if self.insert_speed_now is None and obs["p_peg_end"].position[2] < self.insert_z0 - c.probe_depth:
            self.probe_start, self.probe_walls, self.probe_hit_t = obs["p_peg_end"].position[:2].copy(), [], None
            self._goto("probe", obs)
        # Standing on the rim (or stuck at the entrance): search again.
        stuck_time = c.stuck_time if self.on_chamfer else c.stuck_time_no_chamfer
        stuck_on_top = self._elapsed(obs) > stuck_time and obs["p_peg_end"].position[2] > self.insert_z0 - c.stuck_descent
        if stuck_on_top and not self.retried:
            self._retry_line(obs)
        elif obs["p_peg_end"].position[2] > self.z_contact + c.lift_out or stuck_on_top:
            self._next_pass(obs)
        return twist

    def _probe(self, obs):
        """The bore's lateral play: pressed with probe_force against the wall along +d, then along -d, each
        wall's position read once the force has settled; then insert on at the speed the play allows."""
        c = self.config
        sign = 1.0 if not self.probe_walls else -1.0
        f_wall = -sign * c.probe_force * self.d[:2]  # what the wall pushes back with, settled
        f_error = self.f_filtered[:2] - f_wall
        twist = np.zeros(6)
        twist[:2] = _clip_norm(c.probe_admittance * f_error, c.probe_speed)
        twist[3:] = self._held_rotation(obs)
        along = float(obs["p_peg_end"].position[:2] @ self.d[:2])
        if norm(f_error) < c.probe_force_tolerance:
            self.probe_hit_t = obs.t if self.probe_hit_t is None else self.probe_hit_t
            self.samples.append(along)
        else:
            self.probe_hit_t, self.samples = None, []
        if self.probe_hit_t is not None and obs.t - self.probe_hit_t >= c.probe_dwell:
            self.probe_walls.append(float(np.mean(self.samples)))
            self.samples, self.probe_hit_t, self.phase_start = [], None, obs.t
            if len(self.probe_walls) == 2:
                self._end_probe(obs, self.probe_walls[0] - self.probe_walls[1])
        elif sign * (along - float(self.probe_start @ self.d[:2])) > c.probe_max_travel or self._elapsed(obs) > c.probe_max_time:
            self._end_probe(obs, None)  # no wall where a bore has one
        return twist

    def _end_probe(self, obs, play: float | None) -> None:
        c = self.config
        self.insert_play = play
        self.insert_speed_now = (c.insert_speed if play is None else
                                 float(np.interp(play, [c.play_slow, c.play_fast], [c.insert_speed, c.insert_fast_speed])))
        self._goto("insert", obs)


# Registered as "kpam2" for peg_hole in policies.agents.kpam2_peg_hole_follow, with its variant in shadow.
