"""The kpam2 peg-hole agent in shadow of another driver (DAgger's labels): ``Kpam2Config.follow``.

In shadow, kpam2 is shown what the robot does but its commands never run (``recorders.episode``'s
``make_shadow`` turns ``follow`` on). Its approaches end only once the keypoint stands within
``approach_tolerance`` (0.3 mm) of their targets, which a learner driving the robot rarely does: replayed on
learner trials, the plain agent never left its first approach and labelled every tick "go to a point 60 mm
out". Following, an approach also ends where the robot goes down or touches within ``follow_reach`` of its
target after having left the surface, so the measures, the flush, the slide, its dip and the next line run on
what the robot does and label that. Away from the target (a slide carried on past a line's end) the approach
goes on: its label is the way to the next line. This module registers ``kpam2`` for peg-hole: the plain
agent, or this one where its config says ``follow``.
"""

from __future__ import annotations

from kpam2_data.small_linalg import norm
from kpam2_data.state import KeypointObservation
from policies.agents.base import register_agent
from policies.agents.kpam2_peg_hole import Kpam2Agent
from policies.agents.kpam2_peg_hole_config import Kpam2Config


class FollowingKpam2Agent(Kpam2Agent):
    def reset(self, obs: KeypointObservation) -> None:
        super().reset(obs)
        self.lifted = False  # off the surface since this phase began

    def _goto(self, phase: str, obs: KeypointObservation) -> None:
        super()._goto(phase, obs)
        self.lifted = False

    def _approach(self, obs):
        twist = super()._approach(obs)
        if self.phase == "approach" and self._followed_down(obs):
            self._goto("touch", obs)
        return twist

    def _followed_down(self, obs) -> bool:
        """The robot went down or touched by this approach's target: the approach is over."""
        c = self.config
        self.lifted = self.lifted or self.f_filtered[2] < 0.5 * c.touch_force  # a new touch, not the last one's press
        near = norm((self._approach_target() - obs["p_peg_end"].position)[:2]) < c.follow_reach
        return self.lifted and near and (self.f_filtered[2] > c.touch_force or self.vz < -0.5 * c.touch_slow_speed)


@register_agent("kpam2", Kpam2Config, tasks=("peg_hole",))
def _make(config: Kpam2Config, spec: str) -> Kpam2Agent:
    return (FollowingKpam2Agent if config.follow else Kpam2Agent)(config)
