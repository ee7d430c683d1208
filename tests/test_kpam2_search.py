"""The peg-hole kpam2 agent's decisions after a dip and on the rim, and its limits in contact, driven tick by
tick with scripted keypoint heights and wrenches (what the agent reads), at its 100 Hz.

The trials in DART are what show these steps pay (round pegs, seed 1100 and 1200 training trials: 16/56 failed
before them, 8/56 after); these tests pin the decisions themselves: where the centring steps go and where it
locks, and that a peg stuck on the rim is searched for again on its own line once, then on the next line.
"""

from __future__ import annotations

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.state import KeypointObservation
from policies.agents import make_agent

DT = 0.01
PRESS = 3.0  # N, the search's press force: the scripted surface pushes back with it


def _obs(t: float, p: np.ndarray, R: np.ndarray, fz: float = PRESS, wrench=None) -> KeypointObservation:
    wrench = np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0]) if wrench is None else np.asarray(wrench, dtype=float)
    return KeypointObservation(t, {"p_peg_end": OrientedKeypoint("p_peg_end", p.copy(), R.copy()),
                                   "p_hole_top": OrientedKeypoint("p_hole_top", np.zeros(3), np.eye(3))}, wrench)


def _searching_agent(p0: np.ndarray):
    """A kpam2 agent past its two measurements (lowest point 6 mm along d, end centre at the keypoint) and
    its flush (upright as perceived), its filters settled on the pressing force."""
    agent = make_agent("kpam2")
    agent.reset(_obs(0.0, p0, agent.R_tilt))
    agent.r_contact = 0.006 * agent.d
    agent.r_back = -0.006 * agent.d
    agent.c_tip = np.zeros(3)
    agent.z_contact = agent.z_contact_back = 0.0
    agent.flushed = True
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


@pytest.mark.parametrize("push", [-0.5, 0.5, 0.05])
def test_the_first_centring_step_goes_the_way_the_edge_pushed_the_sinking_peg(push):
    """A shallow dip whose sink read ``push`` N across the line (along n) steps that way first; a push under
    center_force_min says nothing, and the first step is along +n."""
    p = np.array([0.002, -0.001, -0.0001])
    agent = _searching_agent(p)
    agent.dip_surface_z = 0.0
    agent._goto("sink", _obs(0.0, p, agent.R_tilt))
    wrench = np.concatenate([push * agent.n[:2], [PRESS, 0.0, 0.0, 0.0]])
    t = 0.0
    while agent.phase == "sink":
        agent.act(_obs(t, p, agent.R_tilt, wrench=wrench))
        t += DT
    assert agent.phase == "center"
    side = np.sign(push) if abs(push) >= agent.config.center_force_min else 1.0
    assert agent.center_offset == pytest.approx(side * agent.config.center_step)


def test_a_deep_dip_locks_at_once():
    p = np.array([0.0, 0.0, -0.0006])
    agent = _searching_agent(p)
    agent.dip_surface_z = 0.0  # 0.6 mm down: deeper than center_below
    agent._goto("sink", _obs(0.0, p, agent.R_tilt))
    phases, _, _ = _run(agent, p, lambda q: -0.0006, 0.0, lambda a: a.phase != "sink")
    assert agent.phase == "lock" and "center" not in phases


@pytest.mark.parametrize("across", [0.0, 0.6])
def test_a_lock_that_slides_off_along_a_wall_searches_again_where_it_stands(across):
    """Pushed along d without going down, a lock slides off: straight along d (a flat surface, ``across`` 0) the
    dip was no hole and the next line is searched; turned across the line as a round opening's wall turns it
    (``across`` mm along n per mm along d), the same line is searched again once, through where it stands."""
    p = np.array([0.001, 0.0, 0.0])
    agent = _searching_agent(p)
    agent.lock_start = p[:2].copy()
    agent._goto("lock", _obs(0.0, p, agent.R_tilt))
    step = agent.config.push_speed * DT * (agent.d[:2] + across * agent.n[:2]) / np.hypot(1.0, across)
    t = 0.0
    while agent.phase == "lock" and t < agent.config.lock_max_time:
        agent.act(_obs(t, p, agent.R_tilt))
        p[:2] += step
        t += DT
    assert agent.phase == "approach"
    if across:
        assert agent.retried and agent.pass_index == 0
        np.testing.assert_allclose(agent._line_start(), (p - np.append(step, 0.0) + agent.r_contact) * [1, 1, 0]
                                   + agent.config.retry_back * agent.d, atol=1e-12)
    else:
        assert agent.pass_index == 1 and not agent.retried


@pytest.mark.parametrize("on_chamfer", [True, False])
def test_a_peg_stuck_on_the_rim_searches_its_own_line_once_then_the_next(on_chamfer):
    """It waits stuck_time for the first millimetre behind a chamfer the lock felt (lego took up to 2.8 s
    there), stuck_time_no_chamfer where it felt none (the bore found, that took at most 0.84 s)."""
    p = np.array([0.0015, -0.0005, 0.0])
    agent = _searching_agent(p)
    agent.on_chamfer = on_chamfer
    wait = agent.config.stuck_time if on_chamfer else agent.config.stuck_time_no_chamfer
    agent._goto("insert", _obs(0.0, p, agent.R_tilt))
    phases, p, t = _run(agent, p, lambda q: 0.0, 0.0, lambda a: a.phase == "approach")
    assert wait < t < wait + 0.05 and agent.pass_index == 0
    # The new line runs through where the lowest point stands, starting retry_back outside it along +d.
    np.testing.assert_allclose(agent._line_start(), (p + agent.r_contact) * [1, 1, 0] + agent.config.retry_back * agent.d,
                               atol=1e-12)
    agent._goto("insert", _obs(t, p, agent.R_tilt))
    _run(agent, p, lambda q: 0.0, t, lambda a: a.phase == "approach")
    assert agent.pass_index == 1 and agent.line_override is None and not agent.retried


def test_each_tilt_slows_its_touch_near_its_own_last_touch_height():
    """Tilted back (the second measurement), the keypoint lands up to 2 e sin(tilt) higher or lower than tilted
    forwards: that first touch descends slowly all the way from the approach; touches tilted forwards slow
    down only near the height of the last forward touch."""
    agent = make_agent("kpam2")
    c = agent.config
    p = np.array([0.05, 0.05, 0.0025])
    agent.reset(_obs(0.0, p, agent.R_tilt, fz=0.0))
    agent.z_contact, agent.r_contact = 0.0, 0.006 * agent.d  # past the first measurement
    agent.R_search = agent.R_tilt_back
    agent._goto("touch", _obs(0.0, p, agent.R_tilt_back, fz=0.0))
    assert agent.act(_obs(0.01, p, agent.R_tilt_back, fz=0.0)).twist[2] == pytest.approx(-c.touch_slow_speed)
    agent.r_back = -0.006 * agent.d  # past both and the flush: a slide's touch, 2.5 mm above the last forward touch
    agent.flushed = True
    agent.R_search = agent.R_tilt
    assert agent.act(_obs(0.02, p, agent.R_tilt, fz=0.0)).twist[2] == pytest.approx(-c.touch_speed)
    p[2] = 0.001
    assert agent.act(_obs(0.03, p, agent.R_tilt, fz=0.0)).twist[2] == pytest.approx(-c.touch_slow_speed)


def test_the_first_touch_descends_slowly_all_the_way_from_its_approach():
    """Its surface may lie anywhere up to twice the detection error plus the lowest point's drop above the
    believed top: a brick_4x4 met it at 8 mm/s 10 mm above (61.8 N)."""
    agent = make_agent("kpam2")
    c = agent.config
    p = np.array([0.04, 0.04, c.approach_height])
    agent.reset(_obs(0.0, p, agent.R_tilt, fz=0.0))
    agent._goto("touch", _obs(0.0, p, agent.R_tilt, fz=0.0))
    assert agent.act(_obs(0.01, p, agent.R_tilt, fz=0.0)).twist[2] == pytest.approx(-c.touch_slow_speed)


def test_a_slide_that_loses_its_support_stops_sideways_and_holds_up():
    """Dragged on while the lowest point drops into a narrow port, it struck the far wall at 10 mm/s."""
    p = np.array([0.01, 0.0, 0.0])
    agent = _searching_agent(p)
    c = agent.config
    agent._goto("slide", _obs(0.0, p, agent.R_tilt))
    for k in range(1, 20):
        twist = agent.act(_obs(k * DT, p, agent.R_tilt)).twist
    assert float(twist[:3] @ agent.d) == pytest.approx(-c.slide_speed)  # sliding along -d
    twist = agent.act(_obs(0.2, p, agent.R_tilt, fz=0.0)).twist  # the surface under the lowest point is gone
    np.testing.assert_allclose(twist[:2], 0.0)
    assert twist[2] == pytest.approx(c.touch_slow_speed)


def test_straightening_pushes_into_the_corner_no_faster_down_than_its_limit():
    """On a chamfer the corner push wants 3 N down; with the end sinking freely into the bore (no vertical
    force) it must not chase that force down while the peg is still tilted."""
    p = np.array([0.0, 0.0, -0.001])
    agent = _searching_agent(p)
    agent.r_contact = np.zeros(3)  # rotate about the keypoint itself: the twist is the corner push alone
    agent.on_chamfer, agent.lock_start = True, p[:2].copy()
    agent.f_filtered = np.zeros(6)
    agent._goto("straighten", _obs(0.0, p, agent.R_tilt, fz=0.0))
    twist = agent.act(_obs(0.01, p, agent.R_tilt, fz=0.0)).twist
    assert twist[2] == pytest.approx(-agent.config.straighten_max_descent)


def test_the_insertion_turns_its_yaw_with_a_steady_yaw_torque_up_to_its_bound():
    p = np.array([0.0, 0.0, -0.002])
    agent = _searching_agent(p)
    c = agent.config
    agent.on_chamfer = True  # felt in the lock: the insertion waits stuck_time on it
    agent._goto("insert", _obs(0.0, p, np.eye(3)))
    wrench = [0.0, 0.0, c.insert_force, 0.0, 0.0, 0.02]  # pressed on the chamfer, its yaw torque 0.02 N m
    agent.act(_obs(0.0, p, np.eye(3), wrench=wrench))
    yaws = []
    for k in range(1, 1001):
        agent.act(_obs(k * DT, p, np.eye(3), wrench=wrench))
        yaws.append(float(se3.so3_log(agent.R_hold)[2]))
    assert 0.0 < yaws[99] < yaws[199]  # turning with the torque
    assert yaws[-1] == pytest.approx(np.deg2rad(c.insert_align_max_deg), rel=1e-6)  # and no further than its bound
    np.testing.assert_allclose(se3.so3_log(agent.R_hold)[:2], 0.0, atol=1e-12)  # yaw only


def test_an_approach_from_below_its_height_rises_before_it_moves_or_turns():
    """A plug whose end is still in the port's mouth (its insert gave up) must not turn towards the search's
    tilt or move sideways before it is clear of the surface."""
    p = np.array([0.0, 0.0, 0.0])
    agent = _searching_agent(p)
    agent._goto("approach", _obs(0.0, p, np.eye(3)))
    twist = agent.act(_obs(0.01, p, np.eye(3), fz=0.0)).twist
    np.testing.assert_allclose(twist[[0, 1, 3, 4, 5]], 0.0)
    assert twist[2] > 0.0


def test_approaches_move_faster_than_any_phase_in_contact():
    """Free space above the fixture: up to approach_max_speed; every phase that can touch: at most max_speed."""
    p = np.array([0.05, 0.05, 0.03])
    agent = _searching_agent(p)
    c = agent.config
    assert c.approach_max_speed > c.max_speed
    agent._goto("approach", _obs(0.0, p, agent.R_tilt))  # its target, the line start, is 7 cm away
    fast = agent.act(_obs(0.01, p, agent.R_tilt, fz=0.0))
    assert np.linalg.norm(fast.twist[:3]) == pytest.approx(c.approach_max_speed)
    agent._goto("hop", _obs(0.02, p, agent.R_tilt))
    agent.hop_target = p + [0.05, 0.0, 0.0]
    held = agent.act(_obs(0.03, p, agent.R_tilt, fz=0.0))
    assert np.linalg.norm(held.twist[:3]) == pytest.approx(c.max_speed)


def _probe_in_bore(play: float | None, arm_stiffness: float = 1000.0):
    """Insert until probe_depth is passed, then tick the probe in a bore along d: the keypoint follows the
    servo's reference (which integrates the commanded twist) through the arm's lateral spring until a wall
    at +-play/2 stops it, and the wall pushes back with the spring's force. ``play=None``: no walls."""
    agent = _searching_agent(np.zeros(3))
    c = agent.config
    agent._goto("insert", _obs(0.0, np.zeros(3), np.eye(3), fz=0.0))
    agent.act(_obs(0.0, np.zeros(3), np.eye(3), fz=0.0))
    ref = x = 0.0  # along d
    t, forces = DT, []
    while agent.phase != "insert" or t < 2 * DT:
        p = np.array([0.0, 0.0, -c.probe_depth - 0.001]) + x * agent.d
        f = -arm_stiffness * (ref - x) if play is not None and ref != x else 0.0
        forces.append(abs(f))
        out = agent.act(_obs(t, p, np.eye(3), fz=0.0, wrench=[*(f * agent.d[:2]), 0.0, 0.0, 0.0, 0.0]))
        ref += float(out.twist[:2] @ agent.d[:2]) * DT
        x = ref if play is None else float(np.clip(ref, -play / 2, play / 2))
        t += DT
        assert t < 5.0, agent.phase
    return agent, t, max(forces)


@pytest.mark.parametrize("play, fast", [(0.0002, True), (0.00005, False), (None, False)])
def test_the_insertion_goes_faster_only_in_a_bore_whose_play_it_has_measured_wide(play, fast):
    """A printed bore (0.2 mm of play) is inserted on at insert_fast_speed, a lego one (0.05 mm) and one
    with no wall within reach at insert_speed; the probe presses no harder than about its force."""
    agent, t, peak = _probe_in_bore(play)
    c = agent.config
    assert agent.insert_speed_now == pytest.approx(c.insert_fast_speed if fast else c.insert_speed)
    assert peak < 1.5 * c.probe_force
    assert t < 2 * c.probe_max_time + 0.1
    twist = agent.act(_obs(t, np.array([0.0, 0.0, -c.probe_depth - 0.001]), np.eye(3), fz=0.0)).twist
    assert twist[2] == pytest.approx(-agent.insert_speed_now)


def test_a_fast_insertion_that_reads_a_contact_goes_on_slowly_for_good():
    """Caught between the rim and the far wall, a peg read 4-16 N before each 16-78 N wedge at 8 mm/s."""
    agent, t, _ = _probe_in_bore(0.0002)
    c = agent.config
    p = np.array([0.0, 0.0, -c.probe_depth - 0.001])
    assert agent.act(_obs(t, p, np.eye(3), fz=0.0)).twist[2] == pytest.approx(-c.insert_fast_speed)
    agent.act(_obs(t + DT, p, np.eye(3), wrench=[0.0, 0.0, c.insert_fast_max_force + 0.5, 0.0, 0.0, 0.0]))
    for k in range(2, 30):  # the contact is gone again: the insertion stays slow
        twist = agent.act(_obs(t + k * DT, p, np.eye(3), fz=0.0)).twist
    assert agent.insert_speed_now == c.insert_speed and twist[2] == pytest.approx(-c.insert_speed)


def test_a_fast_insertion_slows_where_a_peg_off_the_axis_would_reach_the_far_wall():
    """Deeper than play / tan(insert_tilt_deg) a peg that far off the bore's axis touches the far wall at the
    rim: at 8 mm/s, pegs 0.55-0.81 deg off wedged there in one tick (64-85 N)."""
    agent, t, _ = _probe_in_bore(0.0002)
    c = agent.config
    assert agent.insert_speed_now == pytest.approx(c.insert_fast_speed)
    reach = agent.insert_play / np.tan(np.deg2rad(c.insert_tilt_deg))
    assert 0.0001 < agent.insert_play < 0.00021 and 0.008 < reach < 0.013
    p = np.array([0.0, 0.0, -c.probe_depth - 0.001])
    descent = []  # (depth below where the insertion began, commanded vertical speed), the peg free in the bore
    while agent.insert_z0 - p[2] < reach + c.insert_deep_ramp + 0.002:
        vz = agent.act(_obs(t, p, np.eye(3), fz=0.0)).twist[2]
        descent.append((agent.insert_z0 - p[2], vz))
        p[2] += vz * DT
        t += DT
    assert agent.phase == "insert"
    assert all(vz == pytest.approx(-c.insert_fast_speed) for depth, vz in descent if depth < reach)
    assert all(vz == pytest.approx(-c.insert_deep_speed) for depth, vz in descent if depth > reach + c.insert_deep_ramp)
    assert all(-c.insert_fast_speed - 1e-9 <= vz <= -c.insert_deep_speed + 1e-9 for _, vz in descent)  # never held up


def test_the_flush_lays_the_end_flat_and_takes_that_pose_as_upright():
    """The grasp's tilt (a picked peg's 1-2 degrees) is invisible to the tracked keypoint. Pressed on the top,
    the end's edge turns it with F x half its width until it lies flat; where it does, the peg stands square to
    the top, and the search tilts about that pose. Scripted: the end lies flat at R_flat, a restoring edge
    torque about the end's centre whenever the keypoint is turned off it."""
    agent = make_agent("kpam2")
    c = agent.config
    R_flat = se3.so3_exp([0.02, -0.012, 0.0])  # 1.3 degrees off the perceived axis
    p = np.array([0.06, 0.0, 0.0])
    agent.reset(_obs(0.0, p, np.eye(3), fz=0.0))
    agent.r_contact, agent.r_back, agent.c_tip = 0.008 * agent.d, -0.008 * agent.d, np.zeros(3)
    agent.z_contact = agent.z_contact_back = 0.0012  # tilted touches: the lowest points 1.1 mm below the centre
    assert agent._upright_touch_z() == pytest.approx(0.0012 - 0.008 * np.sin(np.deg2rad(c.tilt_deg)))
    agent.R_search = agent.R_up
    agent._goto("touch", _obs(0.0, p, np.eye(3), fz=0.0))
    p[2] = 0.004  # the approach's end, 2.8 mm over the upright touch height: fast down, then slow
    assert agent.act(_obs(0.01, p, np.eye(3), fz=0.0)).twist[2] == pytest.approx(-c.touch_speed)
    p[2] = 0.0012
    assert agent.act(_obs(0.02, p, np.eye(3), fz=0.0)).twist[2] == pytest.approx(-c.touch_slow_speed)
    agent.f_filtered = np.array([0.0, 0.0, c.measure_force, 0.0, 0.0, 0.0])
    R, t = np.eye(3), 0.03
    agent.act(_obs(t, p, R, fz=c.measure_force))
    assert agent.phase == "flush"
    while agent.phase == "flush":
        e = se3.so3_log(R @ R_flat.T)[:2]
        torque = -c.measure_force * 0.008 * np.tanh(np.linalg.norm(e) / 1e-3) * e / max(np.linalg.norm(e), 1e-12)
        t += DT
        out = agent.act(_obs(t, p, R, wrench=[0.0, 0.0, c.measure_force, *torque, 0.0]))
        R = se3.so3_exp(out.twist[3:] * DT) @ R
    assert agent.phase == "approach" and agent.flushed
    assert np.degrees(np.linalg.norm(se3.so3_log(agent.R_up @ R_flat.T))) < 0.05
    np.testing.assert_allclose(agent.R_tilt, se3.so3_exp(agent.u * np.deg2rad(c.tilt_deg)) @ agent.R_up)
    assert agent.R_search is agent.R_tilt


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_lock_turns_the_yaw_with_the_walls_yaw_torque(sign):
    """A square edge wedged on the rim of the wall its corner slides along pushes back with a yaw torque of a few
    hundredths of a N m: the lock (and the straightening after it) turn the held yaw on with it, up to
    insert_align_max_deg, instead of yielding like a spring to a third of a degree."""
    p = np.array([0.0, 0.0, -0.001])
    agent = _searching_agent(p)
    c = agent.config
    agent.lock_start, agent.lock_low_z, agent.wall_yaw = p[:2].copy(), np.inf, 0.0
    agent._goto("lock", _obs(0.0, p, agent.R_tilt))
    f_corner = agent._corner_force()
    R, yaws = agent.R_tilt.copy(), []
    for k in range(100):  # 1 s: 0.03 N m turns it 1 degree within 0.3 s
        out = agent.act(_obs(k * DT, p, R, wrench=[*f_corner, 0.0, 0.0, sign * 0.03]))
        R = se3.so3_exp(out.twist[3:] * DT) @ R
        yaws.append(agent.wall_yaw)
    assert agent.phase in ("lock", "straighten")
    assert sign * yaws[10] > 0.0 and abs(yaws[-1]) == pytest.approx(np.deg2rad(c.insert_align_max_deg))
    turned = se3.so3_log(R @ agent.R_tilt.T)[2]
    assert sign * turned > np.deg2rad(0.8)


def test_the_lock_keeps_its_yaw_when_the_lowest_corner_alone_explains_the_torque():
    """A USB plug's corner pushed into the port's corner: the push along d does not pass through the plug's
    centre, so its corner reads a yaw torque about it, but none about the corner itself. Turned on with the
    former, plugs entered their ports a degree off."""
    p = np.array([0.0, 0.0, -0.001])
    agent = _searching_agent(p)
    agent.r_contact = np.array([-0.006, -0.00225, 0.0])  # a 12 x 4.5 mm plug's corner, off the line along d
    agent.lock_start, agent.lock_low_z, agent.wall_yaw = p[:2].copy(), np.inf, 0.0
    agent._goto("lock", _obs(0.0, p, agent.R_tilt))
    f = agent._corner_force()
    torque = np.cross(agent.r_contact, f)
    assert abs(torque[2]) > 0.01
    for k in range(100):
        agent.act(_obs(k * DT, p, agent.R_tilt, wrench=[*f, *torque]))
    assert abs(agent.wall_yaw) < np.deg2rad(0.05)


@pytest.mark.parametrize("follow", [False, True])
def test_in_shadow_an_approach_ends_where_the_robot_goes_down_by_its_target(follow):
    """DAgger's labels: another agent drives and kpam2 is only shown what the robot does. A learner going
    down 3 mm beside kpam2's approach target, or touching there, has ended that approach; a robot still
    pressing where the last measure was, or pressing far from the target, has not."""
    agent = make_agent("kpam2", {"follow": follow})
    c = agent.config
    target = c.touch_distance * agent.d + np.array([0.0, 0.0, c.approach_height])
    beside = target + 0.003 * agent.n
    agent.reset(_obs(0.0, beside + [0.0, 0.0, 0.02], agent.R_search, fz=0.0))
    t = 0.0
    for _ in range(30):  # the robot comes down 5 mm/s beside the target, in the air
        t += DT
        agent.act(_obs(t, beside + [0.0, 0.0, 0.02 - 0.005 * t], agent.R_search, fz=0.0))
    assert agent.phase == ("touch" if follow else "approach")
    if not follow:
        return
    p = beside.copy()
    p[2] = 0.0
    for _ in range(200):  # touch, then the first measure (0.8 s)
        t += DT
        agent.act(_obs(t, p, agent.R_search, fz=5.0))
        if agent.phase == "approach":
            break
    assert agent.phase == "approach" and agent.r_contact is not None
    for _ in range(50):  # still pressed where it measured: no new touch
        t += DT
        agent.act(_obs(t, p, agent.R_search, fz=5.0))
    assert agent.phase == "approach"
    for fz in [0.0] * 10 + [5.0] * 10:  # lifted, then pressed again by the target: the second touch
        t += DT
        agent.act(_obs(t, p, agent.R_search, fz=fz))
    assert agent.phase in ("touch", "measure") and agent.r_back is None
    far = make_agent("kpam2", {"follow": True})
    far.reset(_obs(0.0, target + 0.02 * agent.n, far.R_search, fz=0.0))
    for k in range(50):  # pressed 20 mm from the target (a slide carried on past a line's end)
        far.act(_obs(0.01 * (k + 1), target + 0.02 * agent.n - [0.0, 0.0, c.approach_height], far.R_search,
                     fz=0.0 if k < 10 else 5.0))
    assert far.phase == "approach"
