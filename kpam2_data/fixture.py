"""The shapes of a peg-hole instance, from its geometry dict alone, so that the simulator that builds
them and the replay that draws them agree: the hole fixture as boxes and the peg as one solid.

Frames: the fixture frame is ``p_hole_top`` (centred on the opening, at the top surface, z up, out of
the hole); the peg frame is ``p_peg_end`` (at the tip, z along the peg towards the hand).
"""

from __future__ import annotations

import numpy as np

from kpam2_data import se3

ROUND_SEGMENTS = 24  # a round hole is a polygon of this many wall boxes
FIXTURE_REACH = 0.06  # m: the plate reaches this far past the rim (the search starts on it)


def peg_hole_geometry(shape: str, x: float, y: float, length: float, depth: float, clearance: float,
                      chamfer: float) -> dict:
    """The derived geometry dict of a peg and its hole (``sim_dart.objects.Instance.geometry``, the trial
    metadata's ``instance``): a round peg of diameter ``x`` (``y`` ignored) or a box peg ``x`` by ``y``, its hole
    ``clearance`` wider (the total play), ``length``, hole ``depth`` and ``chamfer`` in metres, unchecked."""
    if shape == "round":
        geometry, span = {"peg_d": x, "hole_d": x + clearance}, x
    else:
        geometry = {"peg_x": x, "peg_y": y, "hole_x": x + clearance, "hole_y": y + clearance}
        span = max(x, y)
    geometry.update(shape=shape, peg_length=length, depth=depth, clearance=clearance, chamfer=chamfer,
                    fixture_size=span + 2 * chamfer + 2 * FIXTURE_REACH)
    return geometry


def _chamfer_plate(e_out: np.ndarray, inner: float, chamfer: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """A plate whose face is the 45-degree slope rising from ``inner`` (at depth ``chamfer``) to
    ``inner + chamfer`` (at the top), outwards along the horizontal unit vector ``e_out``."""
    z = np.array([0.0, 0.0, 1.0])
    slope, normal = (e_out + z) / np.sqrt(2), (z - e_out) / np.sqrt(2)
    mid = e_out * (inner + chamfer / 2.0) - z * chamfer / 2.0
    R = np.stack([slope, se3.cross(z, e_out), normal], axis=1)
    # Thickness ``chamfer`` covers the triangle behind the slope.
    return np.array([chamfer * np.sqrt(2), width, chamfer]), se3.make_T(R, mid - normal * chamfer / 2.0)


def hole_fixture_boxes(geometry: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes (size, T_fixture_box) that make the fixture of an instance's ``geometry`` (the dict of
    ``sim_dart.objects.Instance.geometry``; the trial metadata's ``instance`` holds the same keys): a
    plate of thickness ``depth`` on the table with the hole through it and, when the instance has one, a 45-degree chamfer at the rim. The fixture
    frame is ``p_hole_top``: centred on the opening, at the top surface, z up. Below the chamfer the
    walls are at the hole's size; beside the chamfer they stand back by ``chamfer``. A square or
    rectangular hole's plate is a square of side ``fixture_size``; a round hole's is a polygon of
    ``ROUND_SEGMENTS`` wall boxes around the hole that covers that square."""
    g = geometry
    depth, chamfer, outer = g["depth"], g.get("chamfer", 0.0), g["fixture_size"]
    bands = [(lo, hi, grow) for lo, hi, grow in ((-depth, -chamfer, 0.0), (-chamfer, 0.0, chamfer)) if hi - lo > 1e-9]
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    if g["shape"] in ("square", "rect"):
        half = np.array([g["hole_x"] / 2.0, g["hole_y"] / 2.0])
        for lo, hi, grow in bands:
            # x walls span the full outer width; y walls fill between them.
            h, zc = hi - lo, (lo + hi) / 2.0
            ax, ay = half[0] + grow, half[1] + grow
            tx, ty = outer / 2.0 - ax, outer / 2.0 - ay
            for s in (1.0, -1.0):
                boxes.append((np.array([tx, outer, h]), se3.make_T(None, [s * (ax + tx / 2.0), 0.0, zc])))
                boxes.append((np.array([2 * ax, ty, h]), se3.make_T(None, [0.0, s * (ay + ty / 2.0), zc])))
        if chamfer > 0:
            for axis in (0, 1):
                for s in (1.0, -1.0):
                    e_out = np.zeros(3)
                    e_out[axis] = s
                    boxes.append(_chamfer_plate(e_out, half[axis], chamfer, 2 * (half[1 - axis] + chamfer)))
    else:
        r, n = g["hole_d"] / 2.0, ROUND_SEGMENTS
        # The round plate covers the square plate of side ``outer``: a disc of radius outer / 2 ended
        # 6 cm past the rim along the search's diagonal too, and the first touch (6 cm out plus the
        # perception error) came down on its edge, half of the time.
        plate_radius = outer / np.sqrt(2.0)
        for lo, hi, grow in bands:
            inner = r + grow
            thick = plate_radius - inner
            for k in range(n):
                R = se3.rot_z(2 * np.pi * k / n)
                width = 2 * (inner + thick) * np.tan(np.pi / n) * 1.02
                center = R @ np.array([inner + thick / 2.0, 0.0, (lo + hi) / 2.0])
                boxes.append((np.array([thick, width, hi - lo]), se3.make_T(R, center)))
        if chamfer > 0:
            for k in range(n):
                e_out = se3.rot_z(2 * np.pi * k / n)[:, 0]
                boxes.append(_chamfer_plate(e_out, r, chamfer, 2 * (r + chamfer) * np.tan(np.pi / n) * 1.05))
    return boxes


def peg_solid(geometry: dict) -> tuple[str, np.ndarray, np.ndarray]:
    """``(kind, size, T_peg_solid)``: ``("box", [x, y, length], T)`` or ``("cylinder", [radius, length], T)``,
    centred halfway up the peg from its tip."""
    length = geometry["peg_length"]
    T = se3.make_T(None, [0.0, 0.0, length / 2.0])
    if geometry["shape"] in ("square", "rect"):
        return "box", np.array([geometry["peg_x"], geometry["peg_y"], length]), T
    return "cylinder", np.array([geometry["peg_d"] / 2.0, length]), T


def inside_opening(geometry: dict, p_in_hole: np.ndarray) -> bool:
    """Whether a point, in the fixture frame ``p_hole_top``, lies within the hole's cross-section
    (laterally; any height). A peg tip below the top surface but outside it is beside the fixture."""
    g = geometry
    x, y = float(p_in_hole[0]), float(p_in_hole[1])
    if g["shape"] in ("square", "rect"):
        return abs(x) <= g["hole_x"] / 2.0 and abs(y) <= g["hole_y"] / 2.0
    return float(np.hypot(x, y)) <= g["hole_d"] / 2.0
