"""Contact fidelity: the simulator must report peg-wall contact where the geometry puts it, to 10 um.

The fixture is the trials' own (``sim_dart.tasks.peg_hole.build_fixture``, the code ``build_world`` calls) in a world
with the trials' settings (``sim_dart.scene.make_world``); the peg is a free body of its own skeleton with
the trials' peg solid (``make_peg_body``). A probe sets the peg's pose, runs one ``world.step()`` and reads
``world.getLastCollisionResult()``: the contacts the constraint solver acts on, computed at the set pose.

Geometry: ``clearance`` is the total play, so an upright peg centred below any chamfer first touches a
wall at a lateral offset of clearance / 2. Tilted pegs and pegs in the chamfer band have their thresholds
computed here from the peg's corners and the walls' planes. Each check asks for no contact 10 um inside
the threshold and contact 10 um beyond it.

The trials' detector (``make_world``'s) must pass every check. DART's other detectors are checked too; a
known defect is an ``xfail(raises=AssertionError, strict=True)``: a fix shows up as a failure to be looked
at, and an error in the test itself is not taken for the defect.

The last tests are about contacts reported where the geometry has none. Bullet keeps contact points from
earlier steps (persistent manifolds) and updates their distance along the old normal against the old
surface point, i.e. against the surface's plane extended past its edge. DART drops the points with
positive distance, but a point kept after the peg slid past an edge can show a *penetration*: a peg lifted
above the rim still touches the wall, a peg that slid off the chamfer is still pushed by the slope's plane.
"""

from __future__ import annotations

import dartpy as dart
import numpy as np
import pytest

from kpam2_data import se3
from kpam2_data.fixture import ROUND_SEGMENTS
from sim_dart.catalog import load_categories
from sim_dart.scene import iso as _iso, make_world
from sim_dart.tasks.peg_hole import build_fixture, make_peg_body

TOL = 10e-6  # m: how close to the geometry contact must start
DETECTORS = {
    "bullet": dart.collision.BulletCollisionDetector,
    "fcl": dart.collision.FCLCollisionDetector,
    "ode": dart.collision.OdeCollisionDetector,
    "dart": dart.collision.DARTCollisionDetector,
}
TRIAL_DETECTOR = make_world().getConstraintSolver().getCollisionDetector().getType()


def _instance(instance_id: str):
    return next(i for insts in load_categories().values() for i in insts if i.instance_id == instance_id)


def _detectors(known_bad: dict[str, str] | None = None):
    """Parameters over all detectors; ``known_bad`` maps a detector to the defect that makes it fail."""
    known_bad = known_bad or {}
    assert TRIAL_DETECTOR not in known_bad, "the trials' detector must pass"
    return [pytest.param(name, id=name, marks=pytest.mark.xfail(reason=known_bad[name], raises=AssertionError, strict=True))
            if name in known_bad else pytest.param(name, id=name) for name in DETECTORS]


class Probe:
    """The trials' fixture at a trial-like pose and a free peg, in a world of the trials' settings."""

    def __init__(self, instance, detector: str):
        self.world = make_world("contact_probe")
        if detector != TRIAL_DETECTOR:
            self.world.getConstraintSolver().setCollisionDetector(DETECTORS[detector]())
        assert self.world.getConstraintSolver().getCollisionDetector().getType() == detector
        self.T_world_hole = se3.make_T(None, [0.5, 0.0, instance.geometry["depth"]])
        self.fixture, self.fixture_body = build_fixture(instance, self.T_world_hole)
        self.skel = dart.dynamics.Skeleton("probe_peg")
        _, self.peg = self.skel.createFreeJointAndBodyNodePair()
        make_peg_body(self.peg, instance)
        self.world.addSkeleton(self.fixture)
        self.world.addSkeleton(self.skel)

    def contacts(self, T_hole_peg: np.ndarray) -> list:
        """Contacts (point and normal in the hole frame, penetration depth, and the contact force the step's
        constraint solver applied, in the hole frame) of one step from this pose at rest."""
        T = self.T_world_hole @ T_hole_peg
        self.skel.setPositions(dart.dynamics.FreeJoint.convertToPositions(_iso(T)))
        self.skel.setVelocities(np.zeros(6))
        self.world.step()
        R, p = self.T_world_hole[:3, :3].T, self.T_world_hole[:3, 3]
        return [(R @ (c.point - p), R @ c.normal, c.penetrationDepth, R @ c.force)
                for c in self.world.getLastCollisionResult().getContacts()]


def _in_contact(instance, detector: str, T_hole_peg: np.ndarray) -> bool:
    return bool(Probe(instance, detector).contacts(T_hole_peg))  # a fresh world: no history


def _pose(x: float = 0.0, y: float = 0.0, tip_depth: float = 0.005, R=None) -> np.ndarray:
    """p_peg_end (the tip) in the hole frame: tip ``tip_depth`` below the top surface."""
    return se3.make_T(np.eye(3) if R is None else R, [x, y, -tip_depth])


def _check_threshold(instance, detector, make_T, threshold: float, what: str) -> None:
    """No contact at ``threshold - TOL``, contact at ``threshold + TOL`` along the offset of ``make_T``."""
    inside, beyond = threshold - TOL, threshold + TOL
    assert not _in_contact(instance, detector, make_T(inside)), f"{what}: contact at {inside * 1e6:.1f} um, geometry {threshold * 1e6:.1f} um"
    assert _in_contact(instance, detector, make_T(beyond)), f"{what}: no contact at {beyond * 1e6:.1f} um, geometry {threshold * 1e6:.1f} um"


def _box_extent_below(g: dict, T_hole_peg: np.ndarray, z_top: float) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of x and y over the box peg clipped to z <= z_top (exact: a clipped convex polytope's
    extremes are its corners below the plane and its edges' crossings of it)."""
    a, b, L = g["peg_x"], g["peg_y"], g["peg_length"]
    corners = np.array([[sx * a / 2, sy * b / 2, sz * L] for sx in (-1, 1) for sy in (-1, 1) for sz in (0, 1)])
    P = corners @ T_hole_peg[:3, :3].T + T_hole_peg[:3, 3]
    points = [p for p in P if p[2] <= z_top]
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") == 1 and (P[i, 2] - z_top) * (P[j, 2] - z_top) < 0:  # an edge across the plane
                t = (z_top - P[i, 2]) / (P[j, 2] - P[i, 2])
                points.append(P[i] + t * (P[j] - P[i]))
    points = np.array(points)[:, :2]
    return points.min(axis=0), points.max(axis=0)


# --- upright pegs below the chamfer --------------------------------------------------------------------

SQUARE_DIRECTIONS = {"+x": (1, 0), "-x": (-1, 0), "+y": (0, 1), "-y": (0, -1),
                     "corner": (1, 1)}  # towards the hole's corner, where the x wall and the y wall boxes meet


@pytest.mark.parametrize("detector", _detectors())
@pytest.mark.parametrize("instance_id", ["square_20", "brick_2x2", "usb_a"])
def test_box_peg_touches_walls_at_half_clearance(instance_id, detector):
    inst = _instance(instance_id)
    half = inst.geometry["clearance"] / 2
    for name, (ux, uy) in SQUARE_DIRECTIONS.items():
        _check_threshold(inst, detector, lambda s: _pose(ux * s, uy * s), half, f"{instance_id} {name}")


def _round_threshold(g: dict, angle: float) -> float:
    """The round hole is a polygon of wall faces tangent to the hole's circle; along ``angle`` a centred
    cylinder first touches the nearest face, at clearance / 2 / cos(angle to that face's normal) (within
    1 um of the circle's clearance / 2 for 24 faces)."""
    n = 24
    delta = (angle + np.pi / n) % (2 * np.pi / n) - np.pi / n
    return g["clearance"] / 2 / np.cos(delta)


@pytest.mark.parametrize("detector", _detectors({"dart": "DART's own detector misses cylinder-box contact on most "
                                                          "of the round hole's wall boxes (only +x is found)"}))
def test_round_peg_touches_walls_at_half_clearance(detector):
    inst = _instance("round_20")
    for deg in (0.0, 90.0, 180.0, 270.0, 7.5, 52.5):  # 7.5 and 52.5: at a seam between two wall boxes
        u = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
        _check_threshold(inst, detector, lambda s: _pose(*(s * u)), _round_threshold(inst.geometry, np.radians(deg)),
                         f"round_20 at {deg} deg")


# --- tilted box ----------------------------------------------------------------------------------------

TILTS = {  # (R_hole_peg, tip depth)
    "edge_3deg": (se3.so3_exp([0.0, np.radians(3.0), 0.0]), 0.003),  # about y: the -x lower edge leads
    # 3.5 degrees about a horizontal axis 75 degrees from x: one lower corner leads
    "corner_3.5deg": (se3.so3_exp(np.radians(3.5) * np.array([np.cos(np.radians(75)), np.sin(np.radians(75)), 0.0])), 0.002),
}


def test_tilt_geometry_matches_the_closed_form():
    """The clipped-corner extents give the textbook edge-tilt thresholds (a check of the test's geometry)."""
    g = _instance("square_20").geometry
    th, d, a, H = np.radians(3.0), 0.003, g["peg_x"], g["hole_x"]
    lo, hi = _box_extent_below(g, _pose(0.0, 0.0, d, TILTS["edge_3deg"][0]), 0.0)
    assert -H / 2 - lo[0] == pytest.approx(-(H / 2 - a / 2 * np.cos(th)), abs=1e-12)  # lower -x edge meets the -x wall
    assert H / 2 - hi[0] == pytest.approx(H / 2 - a / 2 * np.cos(th) - (d + a / 2 * np.sin(th)) * np.tan(th), abs=1e-12)


@pytest.mark.parametrize("detector", _detectors())
@pytest.mark.parametrize("tilt", list(TILTS))
def test_tilted_box_touches_wall_and_rim_where_geometry_says(tilt, detector):
    """A square peg tilted a few degrees, tip 2-3 mm deep, moved along x: its leading lower edge or corner
    meets the -x wall, and its +x face meets the +x rim edge (the wall's top edge), each where the corners
    say (free window: edge tilt -113.7 to -70.9 um, corner tilt -112.7 to -40.3 um; upright: +-100 um)."""
    inst = _instance("square_20")
    g, (R, depth) = inst.geometry, TILTS[tilt]
    lo, hi = _box_extent_below(g, _pose(0.0, 0.0, depth, R), 0.0)
    lower, upper = -g["hole_x"] / 2 - lo[0], g["hole_x"] / 2 - hi[0]  # the free window of x offsets
    assert upper - lower > 4 * TOL and abs(lower) > g["clearance"] / 2 + TOL  # a window the tilt changes measurably
    assert -g["hole_y"] / 2 - lo[1] < -TOL and g["hole_y"] / 2 - hi[1] > TOL  # y = 0 is clear of the y walls
    # Past the -x wall the offset is negative: "beyond" the threshold is more negative.
    _check_threshold(inst, detector, lambda s: _pose(-s, 0.0, depth, R), -lower, f"{tilt} lower edge on -x wall")
    _check_threshold(inst, detector, lambda s: _pose(s, 0.0, depth, R), upper, f"{tilt} face on +x rim")


# --- the chamfer band ----------------------------------------------------------------------------------

@pytest.mark.parametrize("detector", _detectors())
@pytest.mark.parametrize("instance_id", ["brick_2x2", "usb_a"])
def test_peg_in_chamfer_band_touches_the_slope(instance_id, detector):
    """Tip halfway down the 45-degree chamfer: its lower edge meets the slope at clearance / 2 + chamfer / 2;
    tip at the chamfer's foot (where the slope plate meets the wall box): clearance / 2."""
    inst = _instance(instance_id)
    g = inst.geometry
    half, ch = g["clearance"] / 2, g["chamfer"]
    for tip, threshold in ((ch / 2, half + ch / 2), (ch, half)):
        for name, (ux, uy) in SQUARE_DIRECTIONS.items():
            _check_threshold(inst, detector, lambda s: _pose(ux * s, uy * s, tip), threshold,
                             f"{instance_id} tip {tip * 1e3:.2f} mm deep, {name}")


# --- a tilted round peg's rim on a flat surface ---------------------------------------------------------

RIM_TILT = np.radians(8.0)
RIM_LATERAL_TOL = 0.2e-3  # m: the agent locates the touch from the wrench (tau = r x f)
RIM_SOLID_TOL = 1e-6  # m: how far outside the peg's solid, or the fixture's, a reported point may lie
RIM_AZIMUTHS_DEG = (0.0, 30.0, 45.0, 90.0, 135.0, 225.0, 1.0, 1.8, 100.3, 212.6)  # of the lowest rim point, peg frame
ODE_CYLINDER_RIM = ("ODE's cylinder-box collider: a cylinder's tilted rim pressed 10 um into a box face gets force-carrying "
                    "points 1.4-3.5 mm from the lowest rim point and points at radius R / cos(22.5 deg) (10.82 mm for "
                    "R = 10 mm), as if the cap were clipped as a circumscribed octagon")


# Kept as a CylinderShape for now: regular N-gon prisms (vertices on the circle) pass this test once the vertex
# spacing is under 0.4 mm (N >= pi R / 0.2 mm: 168 for round_20; the solver puts the force on the deepest vertex, so
# the error is up to R pi / N) and pass the wall tests, but under ODE every such model measured was over 2x slower per
# step than the cylinder (triangle mesh: 40-66 contacts; a union of 42 thin boxes: 42 x 24 wall-box pairs; the same
# boxes as a 2 mm tip band under a shortened cylinder: no faster), and far slower still with the face flat on a surface.
# Measured again in trials: a mesh prism with vertices 0.3 mm apart passes this test (force within 0.13 mm of the lowest
# point) and the wall tests under ODE, but gives 75-110 contacts for a rim 10 um into a face, 33 for an upright peg
# 5 um into a wall, and 1000-1800 contacts in the bore (DART's default cap is 1000); a 16-trial batch of round pegs ran
# 3-4x slower. A 0.5 mm mesh disc at the tip under a raised cylinder cut the wall contacts to 12 but still hit 1000+
# in trials and ran about 2x slower, so the trials keep the cylinder and its fault.
# A rounded rim instead (a ring of 0.15 mm spheres 0.5 mm apart under a cylinder raised by 0.15 mm, sphere-box being
# exact in ODE): the force of a rim 10 um into a face lay within 0.25 mm of the rounded rim's lowest point (0.12 mm at
# 0.3 mm spacing), but trials ran 3.3x slower and round pegs stalled 1-2 mm into the bore: 10/24 training trials
# failed against 7/24 with the cylinder (seed 1100, round_12 and round_20 only).


def _trial_peg_is_cylinder() -> bool:
    skel = dart.dynamics.Skeleton("shape_check")
    _, body = skel.createFreeJointAndBodyNodePair()
    make_peg_body(body, _instance("round_20"))
    return any(isinstance(n.getShape(), dart.dynamics.CylinderShape) for n in body.getShapeNodes())


def _tilted_rim_pose(radius: float, azimuth: float, penetration: float, at_xy) -> tuple[np.ndarray, np.ndarray]:
    """(T_hole_peg, lowest rim point): the peg tilted ``RIM_TILT`` about the horizontal axis normal to the
    azimuth, so that its tip rim's point at ``azimuth`` (peg frame) is lowest, placed ``penetration`` below the
    top surface at ``at_xy`` (hole frame)."""
    d = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    R = se3.so3_exp(np.cross([0.0, 0.0, 1.0], d) * RIM_TILT)  # tips d downwards
    lowest = np.array([at_xy[0], at_xy[1], -penetration])
    return se3.make_T(R, lowest - R @ (radius * d)), lowest


@pytest.mark.xfail(_trial_peg_is_cylinder(), reason=ODE_CYLINDER_RIM, raises=AssertionError, strict=True)
@pytest.mark.parametrize("instance_id", ["round_12", "round_20"])
def test_tilted_round_rim_on_the_fixture_top_touches_at_its_lowest_point(instance_id):
    """A round peg tilted 8 degrees, its lowest tip-rim point pressed into the fixture's top surface (clear of
    the hole, the plate's edge and the wall boxes' seams), at azimuths on and off any polygon's vertices.
    Every reported point must lie in both solids (the peg's true cylinder, the fixture's top); at 10 um, every
    point that carries force must lie within 0.2 mm laterally of the lowest rim point (the true rim's overlap
    with the face is a lens of half-width sqrt(2 R h / tan(tilt)), 1.2 mm for R = 10 mm, h = 10 um: being in
    both solids alone is not enough). At 0.1 mm only the points' place in both solids is checked."""
    inst = _instance(instance_id)
    g = inst.geometry
    radius, length = g["peg_d"] / 2, g["peg_length"]
    # On wall box 0's top (centred on +x), where the whole overlap lens (half-width at 0.1 mm below) stays 1 mm
    # clear of the seams with the neighbouring boxes: their overlap has internal faces that give sideways contacts.
    at_xy = (0.045, 0.0)
    lens = np.sqrt(2 * radius * 100e-6 / np.tan(RIM_TILT))
    assert at_xy[0] * np.sin(np.pi / ROUND_SEGMENTS) > lens + 1e-3
    assert at_xy[0] - 2 * radius > g["hole_d"] / 2 and at_xy[0] + 2 * radius < g["fixture_size"] / 2
    missing, outside, off = [], (0.0, ""), (0.0, "")  # (worst value, where)
    for penetration in (10e-6, 100e-6):
        for deg in RIM_AZIMUTHS_DEG:
            T, lowest = _tilted_rim_pose(radius, np.radians(deg), penetration, at_xy)
            contacts = Probe(inst, TRIAL_DETECTOR).contacts(T)
            where = f"{penetration * 1e6:.0f} um deep, azimuth {deg} deg"
            points = np.array([c[0] for c in contacts]).reshape(-1, 3)
            normal_force = np.array([max(float(c[3][2]), 0.0) for c in contacts])
            if not contacts or normal_force.sum() <= 0.0:
                missing.append(where)
                continue
            in_peg = points @ T[:3, :3] - T[:3, 3] @ T[:3, :3]  # hole frame -> peg frame
            out = max(float(np.max(np.hypot(in_peg[:, 0], in_peg[:, 1]) - radius)), float(np.max(-in_peg[:, 2])),
                      float(np.max(in_peg[:, 2] - length)), float(np.max(points[:, 2])),
                      float(np.max(-points[:, 2] - penetration)))
            outside = max(outside, (out, where))
            if penetration < 20e-6:
                carrying = normal_force > 1e-3 * normal_force.sum()
                off = max(off, (float(np.max(np.hypot(*(points[carrying, :2] - lowest[:2]).T))), where))
    assert not missing, f"{instance_id}: no contact force at {missing}"
    assert outside[0] <= RIM_SOLID_TOL and off[0] <= RIM_LATERAL_TOL, (
        f"{instance_id}: a reported point {outside[0] * 1e6:.1f} um outside the peg's solid or the fixture's ({outside[1]}); "
        f"a force-carrying point {off[0] * 1e3:.2f} mm from the lowest rim point ({off[1]})")


# --- contacts where the geometry has none ----------------------------------------------------------------

@pytest.mark.parametrize("instance_id", ["square_20", "usb_a"])
def test_points_kept_at_positive_distance_are_not_contacts(instance_id):
    """Bullet keeps a touched wall's points in its manifold after the peg moves 1-80 um away (visible with
    ``allowNegativePenetrationDepthContacts``), but the solver's step must not report them."""
    inst = _instance(instance_id)
    half = inst.geometry["clearance"] / 2
    probe = Probe(inst, "bullet")
    solver = probe.world.getConstraintSolver()
    assert not solver.getCollisionOption().allowNegativePenetrationDepthContacts
    keep_all = dart.collision.CollisionOption(True, 1000, solver.getCollisionOption().collisionFilter, True)
    assert probe.contacts(_pose(half + 5e-6))
    for away in (1e-6, 20e-6, 50e-6, 80e-6):
        assert probe.contacts(_pose(half - away)) == [], f"contact {away * 1e6:.0f} um from the wall"
        result = dart.collision.CollisionResult()
        solver.getCollisionGroup().collide(keep_all, result)
        depths = [c.penetrationDepth for c in result.getContacts()]
        assert depths and max(depths) == pytest.approx(-away, abs=0.2e-6)  # kept, at the true distance


STALE = "Bullet keeps manifold points after the peg slid past the surface's edge and measures them against the extended plane"


@pytest.mark.parametrize("detector", _detectors({"bullet": STALE}) if TRIAL_DETECTOR != "bullet" else
                         [pytest.param("bullet", marks=pytest.mark.xfail(reason=STALE, raises=AssertionError, strict=True))]
                         + [pytest.param(d, id=d) for d in DETECTORS if d != "bullet"])
def test_no_wall_contact_once_lifted_above_the_rim(detector):
    """An upright square peg touching the +x wall (2 um into its plane), tip 0.3 mm below the rim, lifted in
    0.1 mm steps: from the top surface up the tip is above the wall, and must not touch it."""
    inst = _instance("square_20")
    x = inst.geometry["clearance"] / 2 + 2e-6
    probe = Probe(inst, detector)
    assert probe.contacts(_pose(x, 0.0, 0.3e-3))
    phantom = []
    for tip in np.arange(-0.2e-3, 0.61e-3, 0.1e-3):  # tip height above the top surface
        contacts = probe.contacts(_pose(x, 0.0, -tip))
        if tip > 1e-6 and contacts:
            phantom.append(f"tip {tip * 1e3:.1f} mm above: {len(contacts)} at {max(c[2] for c in contacts) * 1e6:.1f} um")
        if abs(tip) > 1e-6:  # a fresh world (no history) agrees with the geometry
            assert _in_contact(inst, detector, _pose(x, 0.0, -tip)) == (tip < 0)
    assert not phantom, "; ".join(phantom)


@pytest.mark.parametrize("detector", [pytest.param("bullet", marks=pytest.mark.xfail(reason=STALE, raises=AssertionError, strict=True))]
                         + [pytest.param(d, id=d) for d in DETECTORS if d != "bullet"])
def test_no_slope_contact_once_past_the_chamfer(detector):
    """A brick_2x2 peg slides 1 um into the +x chamfer slope down to the chamfer's foot, then goes straight down
    20 um from the +x wall (it has 25 um each side): no contact anywhere below the chamfer."""
    inst = _instance("brick_2x2")
    g = inst.geometry
    half, ch = g["clearance"] / 2, g["chamfer"]
    probe = Probe(inst, detector)
    for tip in np.arange(0.8 * ch, ch, 10e-6):
        probe.contacts(_pose(half + ch - tip + 1e-6, 0.0, tip))
    phantom = []
    for tip in np.arange(ch + 10e-6, ch + 0.6e-3, 10e-6):
        contacts = probe.contacts(_pose(half - 20e-6, 0.0, tip))
        if contacts:
            phantom.append((tip - ch, max(c[2] for c in contacts)))
    assert not _in_contact(inst, detector, _pose(half - 20e-6, 0.0, ch + 0.1e-3))
    assert not phantom, (f"{len(phantom)} steps with contact from {phantom[0][0] * 1e6:.0f} to {phantom[-1][0] * 1e6:.0f} um below the "
                         f"chamfer, reported penetration up to {max(p[1] for p in phantom) * 1e6:.0f} um")
