"""Nominal-frame invariance (paper Sec. III-D) with the real kpam2 agent.

One closed-loop run of the agent against a small kinematic peg-on-plate contact model (in the hole's
frame: a square peg's four tip corners, a spring-and-friction top surface, a square opening with walls)
gives a world-frame sequence of keypoints and keypoint wrenches that walks the agent through every
phase. That sequence, moved rigidly on the table (rotation about z + translation) or by a general
SE(3) transform, is replayed to a fresh agent through NominalFrame: what the agent sees and does in the
nominal frame must not change, and its world twist must be the moved original.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.nominal import NOMINAL_FRAME, NominalFrame
from kpam2_data.state import KeypointObservation
from policies.agents import make_agent

DT = 0.01  # the agent's 100 Hz
N_STEPS = 2500  # 25 s: the search measures twice and descends slowly near the surface
HALF_HOLE = 0.0101
CORNERS = [np.array([sx * 0.01, sy * 0.01, 0.0]) for sx in (1, -1) for sy in (1, -1)]
STIFFNESS, FRICTION, VISCOUS, DEPTH = 10000.0, 0.3, 200.0, 0.02  # N/m: a softer top lets a corner pushed sideways rise like one on a chamfer
ALL_PHASES = {"approach", "touch", "measure", "flush", "slide", "sink", "lock", "straighten", "insert"}


def contact_wrench_world(T_wh, T_wp, twist_w, in_hole):
    """The contact wrench on the peg about p_peg_end, world axes ([f; tau], fz > 0 when pressed down)."""
    T_hw = se3.T_inv(T_wh)
    p_kp = T_wp[:3, 3]
    F = np.zeros(6)
    for i, c_peg in enumerate(CORNERS):
        c_w = se3.transform_point(T_wp, c_peg)
        c = se3.transform_point(T_hw, c_w)
        vel = T_hw[:3, :3] @ (twist_w[:3] + np.cross(twist_w[3:], c_w - p_kp))
        if c[2] >= 0:
            in_hole[i] = False
            continue
        if abs(c[0]) < HALF_HOLE and abs(c[1]) < HALF_HOLE:
            in_hole[i] = True
        f = np.zeros(3)
        if in_hole[i]:  # walls and bottom of the opening
            for ax in (0, 1):
                pen = abs(c[ax]) - HALF_HOLE
                if pen > 0:
                    f[ax] = -np.sign(c[ax]) * STIFFNESS * pen
            if c[2] < -DEPTH:
                f[2] = STIFFNESS * (-DEPTH - c[2])
        else:  # the top surface, with friction
            fn = STIFFNESS * -c[2]
            ft = -VISCOUS * vel[:2]
            if np.linalg.norm(ft) > FRICTION * fn:
                ft *= FRICTION * fn / np.linalg.norm(ft)
            f = np.array([ft[0], ft[1], fn])
        f_w = T_wh[:3, :3] @ f
        F[:3] += f_w
        F[3:] += np.cross(c_w - p_kp, f_w)
    return F


def observe(nominal: NominalFrame, hole_world: OrientedKeypoint, t: float, T_wp: np.ndarray, w_world: np.ndarray):
    peg = OrientedKeypoint.from_T("p_peg_end", T_wp)
    return KeypointObservation(t, {"p_peg_end": nominal.keypoint_to_nominal(peg),
                                   "p_hole_top": nominal.keypoint_to_nominal(hole_world)},
                               nominal.vector6_to_nominal(w_world))


def closed_loop(T_wh, T_wp0):
    """World-frame sequence [(t, T_world_peg, wrench_world)] and the agent's nominal twists and phases."""
    agent = make_agent("kpam2")
    hole = OrientedKeypoint.from_T("p_hole_top", T_wh)
    nominal = NominalFrame.aligned_with(hole)
    T_wp, twist_w, in_hole = T_wp0.copy(), np.zeros(6), [False] * 4
    sequence, twists, phases = [], [], []
    for k in range(N_STEPS):
        t = k * DT
        w_world = contact_wrench_world(T_wh, T_wp, twist_w, in_hole)
        sequence.append((t, T_wp.copy(), w_world))
        obs = observe(nominal, hole, t, T_wp, w_world)
        if k == 0:
            agent.reset(obs)
        out = agent.act(obs)
        twists.append(out.twist.copy())
        phases.append(out.phase)
        twist_w = nominal.vector6_to_world(out.twist)
        T_wp = se3.make_T(se3.so3_exp(twist_w[3:] * DT) @ T_wp[:3, :3], T_wp[:3, 3] + twist_w[:3] * DT)
    return sequence, np.array(twists), phases


def replay(T_wh, sequence):
    """A fresh agent on a recorded world sequence (open loop): nominal twists, world twists, states, phases."""
    agent = make_agent("kpam2")
    hole = OrientedKeypoint.from_T("p_hole_top", T_wh)
    nominal = NominalFrame.aligned_with(hole)
    nom, world, states, phases = [], [], [], []
    for k, (t, T_wp, w_world) in enumerate(sequence):
        obs = observe(nominal, hole, t, T_wp, w_world)
        if k == 0:
            agent.reset(obs)
        out = agent.act(obs)
        nom.append(out.twist.copy())
        world.append(nominal.vector6_to_world(out.twist))
        states.append(obs.state_vector())
        phases.append(out.phase)
    return np.array(nom), np.array(world), np.array(states), phases


T_WORLD_HOLE = se3.make_T(se3.rot_z(0.4) @ se3.so3_exp([0.02, -0.01, 0.0]), [0.5, 0.1, 0.03])
T_WORLD_PEG0 = T_WORLD_HOLE @ se3.make_T(se3.so3_exp([0.01, 0.005, 0.02]), [0.002, -0.001, 0.03])


@pytest.fixture(scope="module")
def recorded():
    sequence, twists, phases = closed_loop(T_WORLD_HOLE, T_WORLD_PEG0)
    return sequence, twists, phases, replay(T_WORLD_HOLE, sequence)


def test_the_sequence_exercises_every_phase(recorded):
    sequence, twists, phases, _ = recorded
    order = [p for p, _ in itertools.groupby(phases)]
    assert set(order) == ALL_PHASES, order
    # the lowest point measured tilted one way, then the other (the tip centre), the end laid flat, then the search
    assert order[:16] == ["approach", "touch", "measure"] * 2 + ["approach", "touch", "flush", "approach", "touch", "slide",
                                                                 "sink", "lock", "straighten", "insert"], order
    assert max(np.linalg.norm(w[:3]) for _, _, w in sequence) > 3.0  # real contact forces in the run
    assert np.ptp(twists, axis=0).min() > 1e-4  # every twist component moves


def test_replay_is_deterministic(recorded):
    _, twists, phases, (nom, _, _, phases2) = recorded
    np.testing.assert_array_equal(nom, twists)
    assert phases2 == phases


def _table_move(rng):
    return se3.make_T(se3.rot_z(rng.uniform(-np.pi, np.pi)), [*rng.uniform(-0.3, 0.3, 2), 0.0])


def _general_move(rng):
    return se3.make_T(se3.random_rotation_of_angle(rng, rng.uniform(0.1, np.pi)), rng.uniform(-1.0, 1.0, 3))


@pytest.mark.parametrize("make_move,seed", [(_table_move, 0), (_table_move, 1), (_table_move, 2),
                                            (_general_move, 3), (_general_move, 4), (_general_move, 5)])
def test_rigid_move_of_the_world_changes_nothing_in_the_nominal_frame(recorded, make_move, seed):
    sequence, _, phases, (nom, world, states, _) = recorded
    G = make_move(np.random.default_rng(seed))
    R_G = G[:3, :3]
    # Everything in the world moves: keypoint poses compose; keypoint wrenches only rotate (their
    # reference point is the keypoint, which moves with them).
    moved = [(t, G @ T_wp, se3.rotate_6(R_G, w)) for t, T_wp, w in sequence]
    nom2, world2, states2, phases2 = replay(G @ T_WORLD_HOLE, moved)
    assert phases2 == phases
    np.testing.assert_allclose(states2, states, atol=1e-9)
    np.testing.assert_allclose(nom2, nom, atol=1e-9)
    np.testing.assert_allclose(world2, np.array([se3.rotate_6(R_G, v) for v in world]), atol=1e-9)


def test_world_frame_inputs_would_not_be_invariant(recorded):
    """Control: the same move without the nominal frame does change the agent's output, so the
    invariance above is the nominal frame's doing, not the agent's indifference."""
    sequence, _, _, _ = recorded
    G = _table_move(np.random.default_rng(7))
    identity = NominalFrame(np.eye(4))
    twists = []
    for seq in (sequence, [(t, G @ T, se3.rotate_6(G[:3, :3], w)) for t, T, w in sequence]):
        agent = make_agent("kpam2")
        hole = OrientedKeypoint.from_T("p_hole_top", T_WORLD_HOLE if seq is sequence else G @ T_WORLD_HOLE)
        out = []
        for k, (t, T_wp, w) in enumerate(seq[:200]):
            obs = observe(identity, hole, t, T_wp, w)
            if k == 0:
                agent.reset(obs)
            out.append(agent.act(obs).twist)
        twists.append(np.array(out))
    assert np.abs(twists[0] - twists[1]).max() > 1e-3


@pytest.mark.parametrize("seed", range(5))
def test_nominal_frame_round_trips(seed):
    rng = np.random.default_rng(seed)
    T_hole = _general_move(rng)
    hole = OrientedKeypoint.from_T("p_hole_top", T_hole)
    nominal = NominalFrame.aligned_with(hole)
    h = nominal.keypoint_to_nominal(hole)
    assert h.frame == NOMINAL_FRAME
    np.testing.assert_allclose(h.T, np.eye(4), atol=1e-12)  # the hole is the nominal frame
    kp = OrientedKeypoint.from_T("p_peg_end", _general_move(rng))
    back = nominal.keypoint_to_world(nominal.keypoint_to_nominal(kp))
    assert back.frame == "world" and back.name == "p_peg_end"
    np.testing.assert_allclose(back.T, kp.T, atol=1e-12)
    np.testing.assert_allclose(nominal.keypoint_to_nominal(kp).T, se3.T_inv(T_hole) @ kp.T, atol=1e-12)
    v = rng.normal(size=6)
    np.testing.assert_allclose(nominal.vector6_to_world(nominal.vector6_to_nominal(v)), v, atol=1e-12)
    np.testing.assert_allclose(nominal.vector6_to_nominal(v), se3.rotate_6(T_hole[:3, :3].T, v), atol=1e-12)
    with pytest.raises(AssertionError):
        NominalFrame.aligned_with(h)  # only from a world-frame keypoint
