"""The 6-DoF-pose baseline's fit (paper Sec. V-C, Table II): "first initialize the alignment with detected
keypoints, then perform ICP fitting between the observed point cloud and geometric template".

``template_points`` samples the surface of a primitive template (a peg category's box or cylinder),
``fixture_template_points`` that of a hole fixture around its opening, and ``fit_pose`` registers the observed cloud to it with small_gicp, starting from the keypoint detection.

Object frame of a template, the peg's own (``kpam2_data.fixture.peg_solid``, ``sim_dart.tasks.peg_hole``):
the origin is ``p_peg_end``, the centre of the peg's end face; z runs along the axis into the peg, so the
solid fills 0 <= z <= length; a box's x and y sides are ``x`` and ``y`` (a square's both ``side``).
Metres throughout.

The observed cloud, cropped to a sphere around the initial guess, is the registration's source and the
template its target: every observed point has a template point to match, while the template's hidden faces
(the back, the face on the table) have no observation and must not be pulled at. A round template's turn
about its axis is not observable: the fit leaves it wherever the registration stops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import small_gicp

from kpam2_data import se3
from kpam2_data.fixture import hole_fixture_boxes
from kpam2_data.mug import handle_boxes

REGISTRATION_TYPES = ("ICP", "PLANE_ICP", "GICP")


@dataclass(frozen=True)
class PoseFitConfig:
    # GICP. Measured on the scenes of tests/test_pose_fit.py (1 mm range noise, starts 5 mm and 5 degrees off,
    # 10 starts each, one thread of a busy 2-core machine): GICP puts p_peg_end within 0.24 mm and 0.9 degrees
    # (box lying; the degrees are its roll about the axis) and 0.32 mm / 0.16 degrees of axis (cylinder
    # standing), 15-19 ms a fit. PLANE_ICP: up to 27 mm / 26 degrees (box), 2.3 mm / 5 degrees (cylinder),
    # 23-91 ms; ICP: up to 23 mm / 17 degrees and 5.1 mm / 16 degrees, 27-135 ms. It is the table points inside the
    # crop, which have no template face of their own, that drag those two: without the table GICP and
    # PLANE_ICP are within 0.3 mm and 0.7 degrees, ICP 1.2 mm and 2.4 degrees.
    registration_type: str = "GICP"
    downsampling_resolution: float = 0.002  # m, voxel size for both clouds
    num_neighbors: int = 10  # points per local normal / covariance estimate
    max_correspondence_distance: float = 0.01  # m: the keypoint error (5 mm) plus its rotation's lever arm
    max_iterations: int = 50
    rotation_epsilon: float = np.deg2rad(0.1)  # convergence: rotation step, rad (small_gicp's default)
    translation_epsilon: float = 1e-4  # convergence: translation step, m (small_gicp's default is 1 mm)
    crop_margin: float = 0.015  # m: the crop sphere reaches this far past the template's farthest point
    min_points: int = 20  # fewer observed points than this inside the crop, downsampled: no fit

    def __post_init__(self):
        if self.registration_type not in REGISTRATION_TYPES:
            raise ValueError(f"pose fit: registration_type must be one of {', '.join(REGISTRATION_TYPES)}, "
                             f"got {self.registration_type!r}")
        lengths = (self.downsampling_resolution, self.max_correspondence_distance, self.crop_margin)
        if not all(v > 0 for v in lengths) or min(self.num_neighbors, self.max_iterations, self.min_points) < 1:
            raise ValueError("pose fit: resolutions, distances and counts must be positive")


@dataclass(frozen=True)
class PoseFit:
    T: np.ndarray  # world_T_object: the fitted pose of the template's frame (p_peg_end)
    converged: bool
    rmse: float  # m, over the observed points within max_correspondence_distance of the fitted template
    # (the table's near the peg included: 3.5-4.5 mm in the tests, 1.0-1.1 mm for the peg's points alone)
    inlier_fraction: float  # of the cropped, downsampled observed points
    iterations: int


def _positive(shape: dict, name: str) -> float:
    value = shape.get(name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
        raise ValueError(f"template: '{name}' must be a positive number in metres, got {value!r}")
    return float(value)


def _ticks(extent: float, spacing: float) -> np.ndarray:
    """Evenly spaced values over [-extent/2, extent/2], ends included, no farther apart than ``spacing``."""
    return np.linspace(-extent / 2.0, extent / 2.0, int(np.ceil(extent / spacing)) + 1)


def _box_surface(size: np.ndarray, spacing: float) -> np.ndarray:
    faces = []
    for axis in range(3):
        u, v = (a for a in range(3) if a != axis)
        gu, gv = np.meshgrid(_ticks(size[u], spacing), _ticks(size[v], spacing), indexing="ij")
        for side in (-1.0, 1.0):
            face = np.empty((gu.size, 3))
            face[:, axis], face[:, u], face[:, v] = side * size[axis] / 2.0, gu.ravel(), gv.ravel()
            faces.append(face)
    return np.unique(np.concatenate(faces), axis=0)  # faces share their edges


def _cylinder_surface(radius: float, length: float, spacing: float) -> np.ndarray:
    def ring(r: float, z: np.ndarray) -> np.ndarray:
        n = max(1, int(np.ceil(2 * np.pi * r / spacing)))
        a, zz = np.meshgrid(np.arange(n) * 2 * np.pi / n, z, indexing="ij")
        return np.stack([r * np.cos(a).ravel(), r * np.sin(a).ravel(), zz.ravel()], axis=1)

    wall = ring(radius, _ticks(length, spacing) + length / 2.0)
    radii = np.linspace(0.0, radius, int(np.ceil(radius / spacing)) + 1)
    caps = [ring(r, np.array([0.0, length])) for r in radii]
    return np.concatenate([wall, *caps])


def template_points(shape: dict, spacing: float) -> np.ndarray:
    """Points (N, 3) on the surface of a peg template in its object frame (see the module docstring), a
    regular grid on each face no coarser than ``spacing``. ``shape`` is a peg entry of objects.yaml:
    ``{"shape": "square", "side", "length"}``, ``{"shape": "rect", "x", "y", "length"}`` or
    ``{"shape": "round", "diameter", "length"}``."""
    if not np.isfinite(spacing) or spacing <= 0:
        raise ValueError(f"template: spacing must be a positive number of metres, got {spacing!r}")
    kind, length = shape.get("shape"), _positive(shape, "length")
    if kind == "round":
        return _cylinder_surface(_positive(shape, "diameter") / 2.0, length, spacing)
    if kind == "square":
        x = y = _positive(shape, "side")
    elif kind == "rect":
        x, y = _positive(shape, "x"), _positive(shape, "y")
    else:
        raise ValueError(f"template: 'shape' must be one of square, rect, round, got {kind!r}")
    return _box_surface(np.array([x, y, length]), spacing) + [0.0, 0.0, length / 2.0]


def fixture_template_points(geometry: dict, spacing: float, reach: float) -> np.ndarray:
    """Points (N, 3) on the surfaces of a hole fixture (``kpam2_data.fixture.hole_fixture_boxes`` of a
    derived peg-hole ``geometry``) in its frame ``p_hole_top``, within ``reach`` of the hole's axis: the
    top face around the opening, the chamfer and the walls. The faces on the table are left out (never
    seen); faces between two of the fixture's boxes stay (inside the solid: nothing observed comes near them)."""
    if not np.isfinite(reach) or reach <= 0:
        raise ValueError(f"template: reach must be a positive number of metres, got {reach!r}")
    points = []
    for size, T_fixture_box in hole_fixture_boxes(geometry):
        box = _box_surface(np.asarray(size, dtype=float), spacing)
        points.append(se3.transform_points(T_fixture_box, box))
    points = np.concatenate(points)
    keep = (np.hypot(points[:, 0], points[:, 1]) <= reach) & (points[:, 2] > -geometry["depth"] + spacing / 2.0)
    return points[keep]


def mug_template_points(geometry: dict, spacing: float) -> np.ndarray:
    """Points (N, 3) on the surface of a mug template (``kpam2_data.mug``: the body's cylinder and the
    handle's boxes) in its frame ``p_bottom``."""
    body = _cylinder_surface(geometry["radius"], geometry["height"], spacing)
    handle = [se3.transform_points(T, _box_surface(np.asarray(size, dtype=float), spacing)) for size, T in handle_boxes(geometry)]
    points = np.concatenate([body, *handle])
    outside = np.hypot(points[:, 0], points[:, 1]) >= geometry["radius"] - spacing / 2.0  # the arms' ends inside the body
    return points[outside | (np.abs(points[:, 2] - geometry["height"] / 2.0) > geometry["handle_span"] / 2.0)]


def coaster_template_points(size: np.ndarray, spacing: float, table_reach: float) -> np.ndarray:
    """Points (N, 3) of a box lying on the table (its top face and sides) and the table around it out to
    ``table_reach``, in the frame at the centre of its top face (z up): the table is in the template, so the
    points the camera sees of it around the box have a face to match."""
    x, y, z = (float(v) for v in size)
    box = _box_surface(np.array([x, y, z]), spacing) + [0.0, 0.0, -z / 2.0]
    gu, gv = np.meshgrid(_ticks(x + 2 * table_reach, spacing), _ticks(y + 2 * table_reach, spacing), indexing="ij")
    table = np.stack([gu.ravel(), gv.ravel(), np.full(gu.size, -z)], axis=1)
    table = table[(np.abs(table[:, 0]) > x / 2.0) | (np.abs(table[:, 1]) > y / 2.0)]
    return np.concatenate([box[box[:, 2] > -z + spacing / 2.0], table])


def _checked_points(points, what: str) -> np.ndarray:
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"pose fit: {what} must be a non-empty (N, 3) array, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"pose fit: {what} has non-finite coordinates")
    return points


def crop_to_template(observed: np.ndarray, template: np.ndarray, T_init: np.ndarray, margin: float) -> np.ndarray:
    """The observed points within ``margin`` of the sphere around the template placed at ``T_init``."""
    centre = (template.min(axis=0) + template.max(axis=0)) / 2.0
    radius = np.linalg.norm(template - centre, axis=1).max() + margin
    return observed[np.linalg.norm(observed - se3.transform_point(T_init, centre), axis=1) <= radius]


def fit_pose(observed, template, T_init, config: PoseFitConfig = PoseFitConfig()) -> PoseFit:
    """Fit the template (object-frame points) to the observed cloud (world points), starting at ``T_init``
    (world_T_object, the keypoint detection)."""
    c = config
    observed, template = _checked_points(observed, "observed cloud"), _checked_points(template, "template")
    T_init = np.asarray(T_init, dtype=float)
    if T_init.shape != (4, 4) or not np.all(np.isfinite(T_init)):
        raise ValueError(f"pose fit: T_init must be a finite 4x4 matrix, got shape {T_init.shape}")
    cropped = crop_to_template(observed, template, T_init, c.crop_margin)
    source, _ = small_gicp.preprocess_points(cropped, c.downsampling_resolution, c.num_neighbors)
    if source.size() < c.min_points:
        raise ValueError(f"pose fit: {source.size()} observed points near the initial guess after downsampling, "
                         f"need {c.min_points}")
    target, target_tree = small_gicp.preprocess_points(template, c.downsampling_resolution, c.num_neighbors)
    result = small_gicp.align(target, source, target_tree, init_T_target_source=se3.T_inv(T_init),
                              registration_type=c.registration_type,
                              max_correspondence_distance=c.max_correspondence_distance,
                              max_iterations=c.max_iterations, rotation_epsilon=c.rotation_epsilon,
                              translation_epsilon=c.translation_epsilon, num_threads=1)
    T_object_world = np.asarray(result.T_target_source)
    seen = se3.transform_points(T_object_world, source.points()[:, :3])
    sq_dists = np.asarray(target_tree.batch_nearest_neighbor_search(seen)[1])
    inliers = sq_dists[sq_dists <= c.max_correspondence_distance ** 2]
    return PoseFit(T=se3.T_inv(T_object_world), converged=bool(result.converged),
                   rmse=float(np.sqrt(inliers.mean())) if len(inliers) else float("nan"),
                   inlier_fraction=float(result.num_inliers) / source.size(), iterations=int(result.iterations))
