"""The peg-hole kpam2 agent's decisions after a dip and on the rim, driven tick by tick with scripted keypoint
heights (what the agent reads), at its 100 Hz.

The trials in DART are what show these steps pay (round pegs, seed 1100 and 1200 training trials: 16/56 failed
before them, 8/56 after); these tests pin the decisions themselves: where the centring steps go and where it
locks, and that a peg stuck on the rim is searched for again on its own line once, then on the next line.
"""

from __future__ import annotations

import numpy as np
import pytest

from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.state import KeypointObservation
from policies.agents import make_agent

DT = 0.01
PRESS = 3.0  # N, the search's press force: the scripted surface pushes back with it


def _obs(t: float, p: np.ndarray, R: np.ndarray, fz: float = PRESS) -> KeypointObservation:
    return KeypointObservation(t, {"p_peg_end": OrientedKeypoint("p_peg_end", p.copy(), R.copy()),
                                   "p_hole_top": OrientedKeypoint("p_hole_top", np.zeros(3), np.eye(3))},
                               np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0]))


def _searching_agent(p0: np.ndarray):
    """A kpam2 agent past its two measurements (lowest point 6 mm along d, end centre at the keypoint),
    its filters settled on the pressing force."""
    agent = make_agent("kpam2")
    agent.reset(_obs(0.0, p0, agent.R_tilt))
    agent.r_contact = 0.006 * agent.d
    agent.r_back = -0.006 * agent.d
    agent.c_tip = np.zeros(3)
    agent.z_contact = 0.0
    agent.f_filtered = np.array([0.0, 0.0, PRESS, 0.0, 0.0, 0.0])
    return agent


def _run(agent, p: np.ndarray, height, t0: float, until, max_ticks: int = 3000):
    """Tick the agent: the keypoint moves as commanded sideways, its height is ``height(p)``; stop when
    ``until(agent)``. Returns the phases seen, the keypoint and the time."""
    t, phases = t0, []
    for _ in range(max_ticks):
        p[2] = height(p)
        out = agent.act(_obs(t, p, agent.R_tilt))
        phases.append(out.phase)
        if until(agent):
            break
        p[:2] += out.twist[:2] * DT
        t += DT
    else:
        raise AssertionError(f"not done in {max_ticks} ticks; phases {sorted(set(phases))}")
    return phases, p, t


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_shallow_dip_steps_across_the_line_to_the_deepest_point_and_locks_there(side):
    """Depth along n (across the line) peaks 3 mm to one side of the dip and falls away beyond: the agent
    tries +n first, turns if that was shallower, keeps stepping while it sinks deeper, and locks at the
    deepest step."""
    p = np.array([0.002, -0.001, -0.0001])
    agent = _searching_agent(p)
    c = agent.config
    origin = p[:2].copy()

    def height(q):
        o = float((q[:2] - origin) @ agent.n[:2]) * side  # towards the deep side is +
        return -0.0001 - 0.00008 * (3.0 - abs(3.0 - o / 0.001)) if o > 0 else -0.0001 + 0.00004 * (-o / 0.001)

    agent.dip_surface_z = 0.0  # the surface before the dip: 0.1 mm above, less than center_below
    agent.lock_start = origin.copy()
    agent._goto("sink", _obs(0.0, p, agent.R_tilt))
    phases, p, _ = _run(agent, p, height, 0.0, lambda a: a.phase == "lock")
    assert "center" in phases
    offset = float((p[:2] - origin) @ agent.n[:2]) * side
    assert offset == pytest.approx(3 * c.center_step, abs=2e-4)
    np.testing.assert_allclose(agent.lock_start, p[:2])


def test_a_deep_dip_locks_at_once():
    p = np.array([0.0, 0.0, -0.0006])
    agent = _searching_agent(p)
    agent.dip_surface_z = 0.0  # 0.6 mm down: deeper than center_below
    agent._goto("sink", _obs(0.0, p, agent.R_tilt))
    phases, _, _ = _run(agent, p, lambda q: -0.0006, 0.0, lambda a: a.phase != "sink")
    assert agent.phase == "lock" and "center" not in phases


def test_a_peg_stuck_on_the_rim_searches_its_own_line_once_then_the_next():
    p = np.array([0.0015, -0.0005, 0.0])
    agent = _searching_agent(p)
    agent._goto("insert", _obs(0.0, p, agent.R_tilt))
    phases, p, t = _run(agent, p, lambda q: 0.0, 0.0, lambda a: a.phase == "approach")
    assert t > 3.0 and agent.pass_index == 0
    # The new line runs through where the lowest point stands, starting retry_back outside it along +d.
    np.testing.assert_allclose(agent._line_start(), (p + agent.r_contact) * [1, 1, 0] + agent.config.retry_back * agent.d,
                               atol=1e-12)
    agent._goto("insert", _obs(t, p, agent.R_tilt))
    _run(agent, p, lambda q: 0.0, t, lambda a: a.phase == "approach")
    assert agent.pass_index == 1 and agent.line_override is None and not agent.retried
