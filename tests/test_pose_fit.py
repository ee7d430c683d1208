"""The 6-DoF-pose baseline's fit: real peg bodies on a table, seen by the simulated depth camera (1 mm range
noise), registered with small_gicp from a keypoint detection 5 mm and 5 degrees off."""

from __future__ import annotations

import subprocess
import sys

import dartpy as dart
import numpy as np
import pytest

from kpam2_data import se3
from policies.pose_fit import PoseFitConfig, fit_pose, template_points
from sim_dart.camera import DepthCameraConfig, capture, look_at
from sim_dart.catalog import load_categories
from sim_dart.scene import add_shape, static_skeleton
from sim_dart.tasks.peg_hole import make_peg_body

TABLE_THICKNESS = 0.05  # m; the table top is z = 0
CAMERA = DepthCameraConfig(fov_deg=30.0, depth_std=0.001)  # about 1.7 mm between rays at 0.5 m
CAMERA_OFFSET = np.array([0.25, 0.15, 0.4])  # m, from the peg's middle: 0.5 m away, 37 degrees off vertical
SPACING = 0.001  # m, template grid
DETECTION_ERROR, DETECTION_ERROR_DEG = 0.005, 5.0
# Measured (10 starts each): the box within 0.24 mm and 0.29 degrees seen from its tip end, 0.91 degrees seen
# from the far end (a roll about its axis; the axis itself within 0.1); the cylinder 0.32 mm, axis 0.16 degrees.
POSITION_TOL, ROTATION_TOL_DEG = 0.0015, 1.5

INSTANCES = {i.instance_id: i for i in load_categories()["printed"]}
BOX, ROUND = INSTANCES["square_20"], INSTANCES["round_20"]  # 20 x 20 x 80 mm; 20 mm x 90 mm


def _lying(instance, yaw: float, xy) -> np.ndarray:
    """world_T_peg of a box peg lying on a side face, its axis at ``yaw``."""
    axis, up = np.array([np.cos(yaw), np.sin(yaw), 0.0]), np.array([0.0, 0.0, 1.0])
    return se3.make_T(np.column_stack([up, np.cross(axis, up), axis]), [*xy, instance.geometry["peg_x"] / 2])


def _standing_tip_up(instance, xy) -> np.ndarray:
    return se3.make_T(np.diag([1.0, -1.0, -1.0]), [*xy, instance.geometry["peg_length"]])


CASES = {  # name: (instance, world_T_peg, which way the camera looks at the peg's middle from)
    "box_lying_tip_seen": (BOX, _lying(BOX, 0.3, [0.02, -0.01]), -1.0),
    "box_lying_far_end_seen": (BOX, _lying(BOX, 0.3, [0.02, -0.01]), 1.0),
    "cylinder_standing": (ROUND, _standing_tip_up(ROUND, [0.01, 0.02]), -1.0),
}


def _cloud(name: str) -> np.ndarray:
    instance, T_world_peg, side = CASES[name]
    table, body = static_skeleton("table", se3.make_T(None, [0.0, 0.0, -TABLE_THICKNESS / 2]))
    add_shape(body, dart.dynamics.BoxShape([0.6, 0.6, TABLE_THICKNESS]), np.eye(4), 0.5)
    peg, body = static_skeleton("peg", T_world_peg)
    make_peg_body(body, instance)  # the trials' own peg: frame p_peg_end, the solid along +z
    middle = se3.transform_point(T_world_peg, [0.0, 0.0, instance.geometry["peg_length"] / 2])
    eye = middle + CAMERA_OFFSET * [side, side, 1.0]
    return capture([table, peg], look_at(eye, middle), CAMERA, np.random.default_rng(0))


@pytest.fixture(scope="module")
def clouds() -> dict[str, np.ndarray]:
    return {name: _cloud(name) for name in CASES}


def _detection(T: np.ndarray, seed: int) -> np.ndarray:
    """The true pose 5 mm off in a random direction and tilted 5 degrees about an axis across the peg."""
    rng = np.random.default_rng(seed)
    axis = np.cross(T[:3, 2], se3.random_unit_vector(rng))
    R = se3.so3_exp(axis / np.linalg.norm(axis) * np.deg2rad(DETECTION_ERROR_DEG)) @ T[:3, :3]
    return se3.make_T(R, T[:3, 3] + DETECTION_ERROR * se3.random_unit_vector(rng))


def _errors(T: np.ndarray, T_true: np.ndarray, round_peg: bool) -> tuple[float, float]:
    """Position error of p_peg_end (m) and rotation error (deg); a cylinder's turn about its axis is not
    observable, so for a round peg only the axis counts."""
    if round_peg:
        angle = np.arccos(np.clip(T[:3, 2] @ T_true[:3, 2], -1.0, 1.0))
    else:
        angle = np.linalg.norm(se3.so3_log(T[:3, :3] @ T_true[:3, :3].T))
    return float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])), float(np.rad2deg(angle))


@pytest.mark.parametrize("name", ["box_lying_tip_seen", "box_lying_far_end_seen", "cylinder_standing"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_fit_from_a_keypoint_detection_recovers_the_pose(clouds, name, seed):
    instance, T_true, _ = CASES[name]
    round_peg = instance.geometry["shape"] == "round"
    T_init = _detection(T_true, seed)
    init_pos, init_rot = _errors(T_init, T_true, round_peg)
    assert init_pos > POSITION_TOL and init_rot > ROTATION_TOL_DEG  # a fit that did nothing would fail
    fit = fit_pose(clouds[name], template_points(instance.params, SPACING), T_init)
    pos, rot = _errors(fit.T, T_true, round_peg)
    assert pos < POSITION_TOL and rot < ROTATION_TOL_DEG, (pos, rot)
    assert fit.iterations >= 1 and 0.0 < fit.inlier_fraction <= 1.0 and np.isfinite(fit.rmse)
    assert fit.converged or round_peg  # a cylinder's free turn about its axis may still be creeping


# A template unlike the instance converges all the same, to a pose that matches the faces the camera sees:
# that is why the baseline fails on instances unlike its template (paper Table II).
@pytest.mark.parametrize("name, template, min_bias", [
    # 8 mm wider: the two seen side faces match, so the axis sits 4 mm off along each (measured 5.6 mm).
    ("box_lying_tip_seen", dict(shape="square", side=0.028, length=0.080), 0.004),
    # 10 mm shorter, its tip end hidden: the far end matches, so the tip is 10 mm off (measured 9.9-10.1 mm).
    ("box_lying_far_end_seen", dict(shape="square", side=0.020, length=0.070), 0.008),
])
def test_a_template_of_the_wrong_size_biases_the_keypoint(clouds, name, template, min_bias):
    instance, T_true, _ = CASES[name]
    for seed in (1, 2):
        fit = fit_pose(clouds[name], template_points(template, SPACING), _detection(T_true, seed))
        assert fit.converged
        assert np.linalg.norm(fit.T[:3, 3] - T_true[:3, 3]) > min_bias


def test_a_wrong_length_does_not_move_a_tip_the_camera_sees(clouds):
    T_true = CASES["box_lying_tip_seen"][1]
    fit = fit_pose(clouds["box_lying_tip_seen"], template_points(dict(shape="square", side=0.02, length=0.07), SPACING),
                   _detection(T_true, 1))
    assert np.linalg.norm(fit.T[:3, 3] - T_true[:3, 3]) < POSITION_TOL


def test_the_same_inputs_give_the_same_fit(clouds):
    T_true = CASES["box_lying_tip_seen"][1]
    template = template_points(BOX.params, SPACING)
    np.testing.assert_array_equal(template, template_points(BOX.params, SPACING))
    first = fit_pose(clouds["box_lying_tip_seen"], template, _detection(T_true, 1))
    again = fit_pose(clouds["box_lying_tip_seen"], template, _detection(T_true, 1))
    np.testing.assert_array_equal(first.T, again.T)
    assert (first.converged, first.rmse, first.inlier_fraction, first.iterations) == \
        (again.converged, again.rmse, again.inlier_fraction, again.iterations)


@pytest.mark.parametrize("shape", [dict(shape="square", side=0.02, length=0.08),
                                   dict(shape="rect", x=0.03, y=0.016, length=0.07),
                                   dict(shape="round", diameter=0.02, length=0.09)])
def test_template_points_lie_on_the_peg_solid_in_the_peg_frame(shape):
    spacing = 0.004  # coarse: the gap check below compares every pair
    points = template_points(shape, spacing)
    length = shape["length"]
    assert points[:, 2].min() == pytest.approx(0.0) and points[:, 2].max() == pytest.approx(length)
    if shape["shape"] == "round":
        radial = np.hypot(points[:, 0], points[:, 1])
        on_cap = np.isclose(points[:, 2], 0.0) | np.isclose(points[:, 2], length)
        assert np.all(radial <= shape["diameter"] / 2 + 1e-12)
        assert np.allclose(radial[~on_cap], shape["diameter"] / 2)
    else:
        half = np.array([shape.get("x", shape.get("side")), shape.get("y", shape.get("side")), length]) / 2
        inner = np.abs(points - [0.0, 0.0, length / 2]) / half
        assert np.allclose(inner.max(axis=1), 1.0)  # every point on some face
    # no gap wider than the spacing: each point has a neighbour within it
    gaps = np.sort(np.linalg.norm(points[:, None] - points[None], axis=2), axis=1)[:, 1]
    assert gaps.max() <= spacing + 1e-9


@pytest.mark.parametrize("observed, message", [
    (np.zeros((0, 3)), "non-empty"),
    (np.zeros((10, 2)), "non-empty"),
    (np.full((100, 3), np.nan), "non-finite"),
    (np.full((100, 3), 1.0), "observed points near the initial guess"),  # all far from the peg
    (np.tile(CASES["box_lying_tip_seen"][1][:3, 3], (100, 1)), "after downsampling"),  # one voxel
])
def test_bad_clouds_are_refused(clouds, observed, message):
    with pytest.raises(ValueError, match=message):
        fit_pose(observed, template_points(BOX.params, 0.004), CASES["box_lying_tip_seen"][1])


def test_bad_templates_poses_and_configs_are_refused(clouds):
    cloud, T_true = clouds["box_lying_tip_seen"], CASES["box_lying_tip_seen"][1]
    template = template_points(BOX.params, 0.004)
    with pytest.raises(ValueError, match="T_init"):
        fit_pose(cloud, template, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="template"):
        fit_pose(cloud, template[:, :2], T_true)
    for shape in (dict(shape="hex", side=0.02, length=0.08), dict(shape="square", side=-0.02, length=0.08),
                  dict(shape="round", length=0.08)):
        with pytest.raises(ValueError, match="template"):
            template_points(shape, SPACING)
    with pytest.raises(ValueError, match="spacing"):
        template_points(BOX.params, 0.0)
    with pytest.raises(ValueError, match="registration_type"):
        PoseFitConfig(registration_type="NDT")


def test_the_fit_runs_without_the_simulator():
    code = "import sys, policies.pose_fit; assert not any(m.split('.')[0] in ('sim_dart', 'dartpy') for m in sys.modules)"
    subprocess.run([sys.executable, "-c", code], check=True)
