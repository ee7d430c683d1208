"""The simulated depth camera ray-casts real DART shapes: a box on a table seen from above."""

from __future__ import annotations

import dartpy as dart
import numpy as np
import pytest

from sim_dart.camera import DepthCameraConfig, capture, look_at, pixel_rays
from sim_dart.scene import add_shape, static_skeleton

TABLE_TOP, BOX_TOP, BOX_HALF = 0.05, 0.12, 0.04  # m
BOX_XY = np.array([0.03, -0.02])


def _scene():
    table, body = static_skeleton("table", np.eye(4))
    add_shape(body, dart.dynamics.BoxShape([1.0, 1.0, 2 * TABLE_TOP]), np.eye(4), 0.5)
    T = np.eye(4)
    T[:3, 3] = [*BOX_XY, (TABLE_TOP + BOX_TOP) / 2]
    box, body = static_skeleton("box", T)
    add_shape(body, dart.dynamics.BoxShape([2 * BOX_HALF, 2 * BOX_HALF, BOX_TOP - TABLE_TOP]), np.eye(4), 0.5)
    return [table, box]


CAMERA = look_at([0.0, 0.0, 0.6], [0.0, 0.0, 0.0])


def test_every_point_lies_on_a_visible_surface_and_the_box_hides_the_table_under_it():
    config = DepthCameraConfig(width=80, height=60)
    points = capture(_scene(), CAMERA, config, np.random.default_rng(0))
    assert len(points) == 80 * 60  # the table fills the view: every ray hits
    tol = 5 * config.depth_std
    inside = np.all(np.abs(points[:, :2] - BOX_XY) < BOX_HALF - tol, axis=1)
    on_box_top = inside & (np.abs(points[:, 2] - BOX_TOP) < tol)
    on_table = ~inside & (np.abs(points[:, 2] - TABLE_TOP) < tol)
    side = np.abs(np.abs(points[:, :2] - BOX_XY).max(axis=1) - BOX_HALF) < tol
    on_side = side & (points[:, 2] > TABLE_TOP - tol) & (points[:, 2] < BOX_TOP + tol)
    assert np.all(on_box_top | on_table | on_side)
    assert on_box_top.sum() > 50 and on_table.sum() > 1000
    assert not np.any(inside & (points[:, 2] < BOX_TOP - tol))  # nothing seen through the box


def test_range_noise_is_the_configured_one_and_the_same_seed_gives_the_same_cloud():
    config = DepthCameraConfig(width=80, height=60, depth_std=0.002)
    first = capture(_scene(), CAMERA, config, np.random.default_rng(7))
    np.testing.assert_array_equal(first, capture(_scene(), CAMERA, config, np.random.default_rng(7)))
    assert not np.array_equal(first, capture(_scene(), CAMERA, config, np.random.default_rng(8)))
    inside = np.all(np.abs(first[:, :2] - BOX_XY) < BOX_HALF - 0.01, axis=1)
    # Near the view's centre a range error is almost all height error.
    assert np.std(first[inside, 2] - BOX_TOP) == pytest.approx(config.depth_std, rel=0.2)
    exact = capture(_scene(), CAMERA, DepthCameraConfig(width=80, height=60, depth_std=0.0), np.random.default_rng(7))
    assert np.abs(exact[np.all(np.abs(exact[:, :2] - BOX_XY) < BOX_HALF - 0.01, axis=1), 2] - BOX_TOP).max() < 1e-6


def test_rays_that_leave_the_scene_give_no_points():
    camera = look_at([0.0, 0.0, 0.6], [0.0, 0.0, 1.0])  # looking up, away from everything
    assert capture(_scene(), camera, DepthCameraConfig(width=8, height=6), np.random.default_rng(0)).shape == (0, 3)


def test_the_optical_frame_looks_at_its_target_with_image_y_down():
    T = look_at([0.4, 0.1, 0.5], [0.5, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    view = np.array([0.1, -0.1, -0.5]) / np.linalg.norm([0.1, -0.1, -0.5])
    np.testing.assert_allclose(T[:3, 2], view, atol=1e-12)
    assert T[2, 1] < 0.0  # image y points down in the world
    rays = pixel_rays(DepthCameraConfig(width=4, height=2, fov_deg=90.0))
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    assert rays[0, 0] < 0 and rays[0, 1] < 0 and rays[-1, 0] > 0 and rays[-1, 1] > 0  # row-major from top left


@pytest.mark.parametrize("bad", [dict(width=0), dict(height=0), dict(fov_deg=180.0), dict(depth_std=-1.0), dict(max_range=0.0)])
def test_a_bad_camera_config_is_refused(bad):
    with pytest.raises(ValueError, match="depth camera"):
        DepthCameraConfig(**bad)
