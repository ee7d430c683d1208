"""The shapes of a wiping trial, from its geometry dicts alone, so that the simulator that builds them,
the judge that erases the ink and the replay that draws both agree: the eraser, the whiteboard and the
ink grid on it.

Frames (``kpam2_data.tasks.wiping``): the eraser frame is ``p_center``, at the centre of the felt face,
z along the felt normal into the eraser (the eraser lies flat on the board when its frame has the
board's rotation), x along its length; ``p_front`` is at (0, -width / 2, 0) of it, same axes: with the
eraser flat on the board and its frame aligned with the board's, ``p_front`` is the felt's edge on the
board edge's side. The board
frame is ``p_board_edge``: on the board's surface at the middle of the wiped edge, x along the edge, y
into the board, z out of the surface. The ink is a grid of square cells on the surface in that frame.
"""

from __future__ import annotations

import numpy as np

from kpam2_data import se3


def eraser_boxes(geometry: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes ``(size, T_center_box)`` of an eraser in its ``p_center`` frame: the felt block (felt face
    at z = 0) and, for a handled eraser, the handle on top of it, off the felt's centre by
    ``handle_dx``, ``handle_dy``. The first box carries the felt."""
    g = geometry
    boxes = [(np.array([g["felt_x"], g["felt_y"], g["body_h"]]), se3.make_T(None, [0.0, 0.0, g["body_h"] / 2]))]
    if g.get("handle_h", 0.0) > 0:
        boxes.append((np.array([g["handle_x"], g["handle_y"], g["handle_h"]]),
                      se3.make_T(None, [g["handle_dx"], g["handle_dy"], g["body_h"] + g["handle_h"] / 2])))
    return boxes


def grasp_point(geometry: dict) -> np.ndarray:
    """The top centre of the part the hand holds (the handle, or the block), in ``p_center``."""
    g = geometry
    if g.get("handle_h", 0.0) > 0:
        return np.array([g["handle_dx"], g["handle_dy"], g["body_h"] + g["handle_h"]])
    return np.array([0.0, 0.0, g["body_h"]])


def eraser_volume(geometry: dict) -> float:
    return float(sum(np.prod(size) for size, _ in eraser_boxes(geometry)))


def T_center_front(geometry: dict) -> np.ndarray:
    """``p_front`` in ``p_center``: the middle of the felt's front (-y) edge."""
    return se3.make_T(None, [0.0, -geometry["felt_y"] / 2, 0.0])


def board_box(board: dict) -> tuple[np.ndarray, np.ndarray]:
    """The whiteboard as one box ``(size, T_edge_box)`` in ``p_board_edge``: ``size_x`` along the edge,
    ``size_y`` into the board, ``thickness`` below the surface."""
    size = np.array([board["size_x"], board["size_y"], board["thickness"]])
    return size, se3.make_T(None, [0.0, board["size_y"] / 2, -board["thickness"] / 2])


def ink_cells(board: dict) -> np.ndarray:
    """(K, 2) centres (x, y) in ``p_board_edge`` of the ink grid: a strip ``ink_length`` along the edge,
    from ``ink_inset`` to ``ink_inset + ink_width`` into the board, in square cells of ``ink_cell``."""
    c = board["ink_cell"]
    nx = max(1, int(round(board["ink_length"] / c)))
    ny = max(1, int(round(board["ink_width"] / c)))
    xs = (np.arange(nx) + 0.5) * c - nx * c / 2
    ys = board["ink_inset"] + (np.arange(ny) + 0.5) * c
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)


def under_felt(cells: np.ndarray, T_edge_center: np.ndarray, geometry: dict) -> np.ndarray:
    """(K,) bool: the cells under the felt face, the felt posed at ``T_edge_center`` (``p_center`` in
    ``p_board_edge``), projected along the board normal."""
    R, p = T_edge_center[:3, :3], T_edge_center[:3, 3]
    d = np.column_stack([cells - p[:2], np.zeros(len(cells))])
    # Solve the cell's felt-plane coordinates along the board normal: felt x, y axes as seen from above.
    A = R[:2, :2]
    try:
        uv = np.linalg.solve(A, d[:, :2].T).T
    except np.linalg.LinAlgError:  # the felt stands on edge: it covers nothing
        return np.zeros(len(cells), dtype=bool)
    return (np.abs(uv[:, 0]) <= geometry["felt_x"] / 2) & (np.abs(uv[:, 1]) <= geometry["felt_y"] / 2)


def erase(erased: np.ndarray, cells: np.ndarray, T_edge_center: np.ndarray, geometry: dict,
          normal_force: float, min_force: float) -> None:
    """Mark erased (in place) the cells under the felt while it presses with at least ``min_force``."""
    if normal_force >= min_force:
        erased |= under_felt(cells, T_edge_center, geometry)
