"""A simulated depth camera at a fixed pose: one ray per pixel, cast against the simulated world itself.

The 6-DoF-pose baseline (paper Sec. V-C, Table II) fits a template to "the observed point cloud"; this is
that observation. A pinhole camera in the optical frame convention (``camera_optical``: z along the view,
x to the image's right, y down) casts each pixel's ray at the collision shapes of the given skeletons with
DART's Bullet detector (ODE and FCL cast no rays; Bullet handles every primitive and mesh) and keeps the
first hit; the range along the ray gets Gaussian noise from the caller's generator (the trial's, so the same
seed gives the same cloud). Rays that hit nothing within ``max_range`` give no point. Points are in the
world frame, metres. Measured here: about 200 k rays/s from Python (160 x 120 rays, all hitting, in 0.09 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import dartpy as dart
import numpy as np


@dataclass(frozen=True)
class DepthCameraConfig:
    width: int = 160  # pixels
    height: int = 120
    fov_deg: float = 60.0  # horizontal field of view
    depth_std: float = 0.001  # m, noise of the range along each ray
    max_range: float = 2.0  # m

    def __post_init__(self):
        if self.width < 1 or self.height < 1:
            raise ValueError(f"depth camera: image size {self.width}x{self.height} must be at least 1x1")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"depth camera: fov_deg {self.fov_deg} must be in (0, 180)")
        if self.depth_std < 0.0 or self.max_range <= 0.0:
            raise ValueError("depth camera: depth_std must be >= 0 and max_range > 0")


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_camera`` (optical frame) of a camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking along ``up``: any image x across the view will do
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def pixel_rays(config: DepthCameraConfig) -> np.ndarray:
    """Unit ray directions in the camera's optical frame, row by row, shape (height * width, 3)."""
    f = (config.width / 2.0) / np.tan(np.deg2rad(config.fov_deg) / 2.0)  # focal length in pixels
    u, v = np.meshgrid(np.arange(config.width) + 0.5 - config.width / 2.0,
                       np.arange(config.height) + 0.5 - config.height / 2.0)
    rays = np.stack([u.ravel() / f, v.ravel() / f, np.ones(u.size)], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def capture(skeletons, T_world_camera: np.ndarray, config: DepthCameraConfig, rng: np.random.Generator) -> np.ndarray:
    """The noisy points (N, 3) of the surfaces of ``skeletons`` that the camera sees, in the world frame."""
    detector = dart.collision.BulletCollisionDetector()
    group = detector.createCollisionGroup()
    for skeleton in skeletons:
        group.addShapeFramesOf(skeleton)
    origin = np.asarray(T_world_camera, dtype=float)[:3, 3]
    directions = pixel_rays(config) @ np.asarray(T_world_camera, dtype=float)[:3, :3].T
    option, result = dart.collision.RaycastOption(), dart.collision.RaycastResult()
    ranges = np.full(len(directions), np.nan)
    for k, direction in enumerate(directions):
        result.clear()
        if group.raycast(origin, origin + config.max_range * direction, option, result) and result.mRayHits:
            ranges[k] = result.mRayHits[0].mFraction * config.max_range
    seen = np.isfinite(ranges)
    ranges = ranges[seen] + rng.normal(0.0, config.depth_std, int(seen.sum()))
    return origin + ranges[:, None] * directions[seen]


def capture_towards(world, target, offset, config: DepthCameraConfig, rng: np.random.Generator) -> np.ndarray:
    """Every surface of ``world`` that a camera at ``target + offset`` (world axes, m), looking at ``target``, sees."""
    target = np.asarray(target, dtype=float)
    T_world_camera = look_at(target + np.asarray(offset, dtype=float), target)
    return capture([world.getSkeleton(i) for i in range(world.getNumSkeletons())], T_world_camera, config, rng)
