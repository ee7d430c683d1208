"""The shapes of a mug, from its geometry dict alone, so that the simulator that builds it and the replay
that draws it agree.

The mug frame is ``p_bottom``: at the centre of the bottom face, z up the mug's axis, x towards the handle.
``p_top`` is the centre of the rim's plane, ``p_handle`` the middle of the handle's outer bar, both with the
mug frame's axes. The body is a solid cylinder (the simulator gives it the mass of a hollow mug through its
category's density); the handle is a C of three boxes on the body's +x side, of the same density.

A mug lying on its side rests on its body and the outer lower edge of its handle's bar (the handle's mass
rolls it there): ``lying_roll`` is the handle's angle below the horizontal then, ``lying_pose`` its pose.
"""

from __future__ import annotations

import numpy as np

from kpam2_data import se3

MUG_KEYS = ("radius", "height", "handle_reach", "handle_span", "handle_thickness", "handle_width")


def mug_geometry(radius: float, height: float, handle_reach: float, handle_span: float, handle_thickness: float,
                 handle_width: float) -> dict:
    """The geometry dict of a mug (``sim_dart.objects.Instance.geometry``, the trial metadata's ``instance``).
    The handle reaches ``handle_reach`` past the body, spans ``handle_span`` of its height (centred), is
    ``handle_thickness`` thick (its bars) and ``handle_width`` wide (along y)."""
    if not 0 < handle_span <= height:
        raise ValueError("the handle must span a positive part of the mug's height, at most all of it")
    if handle_thickness * 2 >= handle_span or handle_thickness >= handle_reach:
        raise ValueError("the handle's bars must be thinner than half its span and than its reach")
    return {"radius": radius, "height": height, "handle_reach": handle_reach, "handle_span": handle_span,
            "handle_thickness": handle_thickness, "handle_width": handle_width}


def handle_boxes(g: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes ``(size, T_bottom_box)`` of the handle: the upper and lower arms from inside the body's wall
    out to the bar, and the outer bar between them."""
    r, reach, span, t, w = g["radius"], g["handle_reach"], g["handle_span"], g["handle_thickness"], g["handle_width"]
    z_mid = g["height"] / 2
    arm_length = reach + 0.005  # into the body, so the arms meet its curved wall
    arm_x = r + reach - arm_length / 2
    boxes = [(np.array([arm_length, w, t]), se3.make_T(None, [arm_x, 0.0, z_mid + (span - t) / 2])),
             (np.array([arm_length, w, t]), se3.make_T(None, [arm_x, 0.0, z_mid - (span - t) / 2])),
             (np.array([t, w, span]), se3.make_T(None, [r + reach - t / 2, 0.0, z_mid]))]
    return boxes


def handle_volume(g: dict) -> float:
    """m^3 of the handle's boxes."""
    return float(sum(np.prod(size) for size, _ in handle_boxes(g)))


def lying_roll(g: dict) -> float:
    """rad the handle (the mug's x) points below the horizontal when the mug lies on its side: the bar's outer
    lower edge, at (r + reach, -width / 2) across the axis, touches the table, ``r`` below the axis."""
    a, b = g["radius"] + g["handle_reach"], g["handle_width"] / 2
    return float(np.arcsin(g["radius"] / np.hypot(a, b)) - np.arctan2(b, a))


def lying_pose(g: dict, xy, axis_yaw: float, side: float) -> np.ndarray:
    """T_world_bottom of a mug lying on the table (z = 0) with its axis's middle above ``xy``, the axis (bottom
    to top) at ``axis_yaw`` and the handle on its left (``side`` +1, seen from above looking along the axis)
    or right (-1), resting as ``lying_roll`` says."""
    axis = np.array([np.cos(axis_yaw), np.sin(axis_yaw), 0.0])
    left = np.array([-np.sin(axis_yaw), np.cos(axis_yaw), 0.0])
    roll = lying_roll(g)
    x = side * np.cos(roll) * left - np.sin(roll) * np.array([0.0, 0.0, 1.0])
    R = np.column_stack([x, np.cross(axis, x), axis])
    return se3.make_T(R, np.array([xy[0], xy[1], g["radius"]]) - axis * g["height"] / 2)


def mug_keypoints(g: dict) -> dict[str, np.ndarray]:
    """T_bottom_keypoint of ``p_bottom``, ``p_top`` and ``p_handle``."""
    return {"p_bottom": np.eye(4),
            "p_top": se3.make_T(None, [0.0, 0.0, g["height"]]),
            "p_handle": se3.make_T(None, [g["radius"] + g["handle_reach"] - g["handle_thickness"] / 2, 0.0, g["height"] / 2])}


def upright_angle(T_world_bottom: np.ndarray) -> float:
    """rad between the mug's axis and the world's up."""
    return float(np.arccos(np.clip(T_world_bottom[2, 2], -1.0, 1.0)))
