"""Kinematic planning from oriented keypoints (kPAM, paper Sec. IV): the grasp of an object standing or lying
on the table, planned from its perceived top keypoint, and the hand's pose servo that executes such plans on
the joint-velocity interface (eq. 2). No simulator imports: these run on the real arm as they are.

A lying object (its top keypoint's axis more than ``lying_axis_deg`` off up; a mug on its side) is taken at
its top end: fingers across the axis, the hand leant from straight down towards the object's bottom.
Straight down, a fingertip reaches past the TCP and met the handle of mugs whose handle ends 12.5 mm from
the rim, and the hand, turned upright with the object at the place, pointed sideways, where the Panda's
wrist (link 6) met the table. The carry turns such an object by 90 degrees or more, and at the place the
hand leans as far from the horizontal as it leant from the vertical at the grasp; the wrist often could
not follow (the last joint past its limit, or the sixth below its lower one). So the planner solves the IK
of the motion's waypoints for each lean and finger order (``limit_margin``) and takes the one that stays
furthest from the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.robot import TCP_OFFSET

# The hand's approach axis (its z) points down the object's axis; its y, the fingers' axis, across the object.
R_TOP_HAND = np.diag([1.0, -1.0, -1.0])


def aligned_rotation(R_end: np.ndarray, R_goal: np.ndarray, symmetry: int) -> np.ndarray:
    """The goal rotation nearest ``R_end`` among ``R_goal`` turned about its z by the object's symmetric
    quarter (half) turns; with symmetry 0 (round), ``R_end`` turned so its z is the goal's, its turn kept."""
    if symmetry == 0:
        z_end, z_goal = R_end[:, 2], R_goal[:, 2]
        axis = se3.cross(z_end, z_goal)
        angle = np.arctan2(np.linalg.norm(axis), float(z_end @ z_goal))
        if np.linalg.norm(axis) < 1e-12:
            return R_end.copy()
        return se3.so3_exp(axis / np.linalg.norm(axis) * angle) @ R_end
    turns = [R_goal @ se3.rot_z(2 * np.pi * k / symmetry) for k in range(symmetry)]
    return min(turns, key=lambda R: np.linalg.norm(se3.so3_log(R @ R_end.T)))


@dataclass(frozen=True)
class GraspPlanConfig:
    held: float = 0.014  # m of the object between the pads, below its perceived top (the pads are 20 mm long)
    symmetry: int = 4  # quarter turns of the object about its axis that give the same grasp (any prism fits 80 mm)
    lying_axis_deg: float = 45.0  # an object whose top keypoint's z is further than this from up lies on its side
    # the hand's leans from straight down towards a lying object's bottom that the planner chooses from: at the
    # place the hand leans as far from the horizontal, and one lean alone left 25 of 100 lying mugs (train)
    # with a waypoint the IK could not reach off the joints' limits, these four 6
    lying_tilts_deg: tuple = (15.0, 30.0, 45.0, 60.0)
    lying_inset: float = 0.004  # m: a lying object's TCP this far in from its perceived top along the axis...
    lying_below: float = 0.004  # m: ...and this far below it (the pads, 20 mm up from the TCP, meet its side)
    approach: float = 0.08  # m: the pre-grasp, straight above the grasp
    lift: float = 0.10  # m straight up after closing
    transit_height: float = 0.10  # m: a carried object moves at least this far above its target
    free_speed: float = 0.25  # m/s of the hand in free space
    approach_speed: float = 0.05  # m/s for the last approach and the lift
    gain: float = 4.0  # 1/s: the pose servo's proportional gain
    max_angular_speed: float = 1.0  # rad/s
    # The servo's twist changes at most this fast: a 0.19 kg mug held 4 cm above its centre of mass slid 12 mm
    # in the fingers when the carry started at full speed in one 10 ms step.
    max_acceleration: float = 0.5  # m/s^2
    max_angular_acceleration: float = 2.0  # rad/s^2
    position_tolerance: float = 0.0005  # m: a waypoint is reached within this
    angle_tolerance: float = 0.002  # rad

    def __post_init__(self):
        if self.held <= 0 or self.approach <= 0 or self.lift <= 0 or self.symmetry < 0:
            raise ValueError("grasp plan: held, approach and lift must be positive, symmetry not negative")


def top_grasp(T_world_top: np.ndarray, R_world_hand_home: np.ndarray, config: GraspPlanConfig) -> np.ndarray:
    """T_world_hand of a grasp from above: the TCP ``held`` below the perceived top keypoint on its axis, the
    fingers across a face, turned (by the object's symmetry) as near the hand's home orientation as it goes."""
    R = aligned_rotation(R_world_hand_home, T_world_top[:3, :3] @ R_TOP_HAND, config.symmetry)
    p_tcp = T_world_top[:3, 3] - config.held * T_world_top[:3, 2]
    return se3.make_T(R, p_tcp - TCP_OFFSET * R[:, 2])


def lying_grasp(T_world_top: np.ndarray, R_world_hand_home: np.ndarray, config: GraspPlanConfig,
                T_action: np.ndarray | None = None, arm=None) -> np.ndarray:
    """T_world_hand of a grasp of a lying object at its top end (module docstring). Of the leans
    (``lying_tilts_deg``) and the two finger orders, with ``T_action`` (the carry's motion of the object, world)
    and ``arm`` (a hand-frame ``JointSpaceController`` and the arm's configuration now) the one whose IK, from
    the pre-grasp to the place in order, stays furthest from the joints' limits; without them the first lean's
    order nearest the home orientation."""
    up = np.array([0.0, 0.0, 1.0])
    axis = T_world_top[:3, 2]
    across = se3.cross(up, axis)
    across /= np.linalg.norm(across)
    p_tcp = T_world_top[:3, 3] - config.lying_inset * axis - config.lying_below * up
    grasps = []
    for tilt in np.deg2rad(config.lying_tilts_deg):
        z = -np.cos(tilt) * up - np.sin(tilt) * axis
        R = np.column_stack([se3.cross(across, z), across, z])
        grasps += [se3.make_T(Rk, p_tcp - TCP_OFFSET * Rk[:, 2]) for Rk in (R, R @ se3.rot_z(np.pi))]
    if T_action is None or arm is None:
        return min(grasps[:2], key=lambda T: np.linalg.norm(se3.so3_log(T[:3, :3] @ R_world_hand_home.T)))
    controller, q = arm
    return max(grasps, key=lambda T: limit_margin(controller, q, [raised(T, config.approach), T, raised(T, config.lift),
                                                                   raised(T_action @ T, config.transit_height), T_action @ T]))


def limit_margin(controller, q0: np.ndarray, poses: list[np.ndarray]) -> float:
    """rad: the nearest any joint comes to a limit over IK solutions of the controller's frame at ``poses``, each
    seeded by the last from ``q0`` (as the pose servo goes through them); -inf if one has none."""
    q, margin = np.asarray(q0, dtype=float), np.inf
    for T in poses:
        q, ok = controller.ik(q, T)
        if not ok:
            return -np.inf
        margin = min(margin, float(np.min(np.minimum(q - controller.q_lower, controller.q_upper - q))))
    return margin


def lies(T_world_top: np.ndarray, config: GraspPlanConfig) -> bool:
    return bool(T_world_top[2, 2] < np.cos(np.deg2rad(config.lying_axis_deg)))


def plan_grasp(T_world_top: np.ndarray, R_world_hand_home: np.ndarray, config: GraspPlanConfig,
               T_action: np.ndarray | None = None, arm=None) -> np.ndarray:
    """``lying_grasp`` for an object that lies on its side, else ``top_grasp``."""
    if lies(T_world_top, config):
        return lying_grasp(T_world_top, R_world_hand_home, config, T_action, arm)
    return top_grasp(T_world_top, R_world_hand_home, config)


def raised(T: np.ndarray, height: float) -> np.ndarray:
    """``T`` moved ``height`` up the world's z."""
    return se3.make_T(None, [0.0, 0.0, height]) @ T


def pose_error(T_current: np.ndarray, T_target: np.ndarray) -> np.ndarray:
    """[dp; dtheta] in world axes, the rotation as the axis-angle from current to target."""
    return np.concatenate([T_target[:3, 3] - T_current[:3, 3], se3.so3_log(T_target[:3, :3] @ T_current[:3, :3].T)])


def servo_twist(T_current: np.ndarray, T_target: np.ndarray, speed: float, config: GraspPlanConfig) -> np.ndarray:
    """The world twist [v; w] that moves a frame towards ``T_target``: proportional, at most ``speed`` m/s."""
    twist = config.gain * pose_error(T_current, T_target)
    for part, limit in ((slice(0, 3), speed), (slice(3, 6), config.max_angular_speed)):
        norm = np.linalg.norm(twist[part])
        if norm > limit:
            twist[part] *= limit / norm
    return twist


def ramp(twist: np.ndarray, previous: np.ndarray, dt: float, config: GraspPlanConfig) -> np.ndarray:
    """``twist``, but changed from ``previous`` by at most the configured accelerations over ``dt``."""
    out = twist.copy()
    for part, limit in ((slice(0, 3), config.max_acceleration), (slice(3, 6), config.max_angular_acceleration)):
        change = twist[part] - previous[part]
        norm = np.linalg.norm(change)
        if norm > limit * dt:
            out[part] = previous[part] + change * (limit * dt / norm)
    return out


def reached(T_current: np.ndarray, T_target: np.ndarray, config: GraspPlanConfig) -> bool:
    e = pose_error(T_current, T_target)
    return bool(np.linalg.norm(e[:3]) < config.position_tolerance and np.linalg.norm(e[3:]) < config.angle_tolerance)
