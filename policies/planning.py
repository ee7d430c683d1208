"""Kinematic planning from oriented keypoints (kPAM, paper Sec. IV): the grasp of an object standing or lying
on the table, planned from its perceived top keypoint, and the hand's pose servo that executes such plans on
the joint-velocity interface (eq. 2). No simulator imports: these run on the real arm as they are.

A lying object (its top keypoint's axis more than ``lying_axis_deg`` off up; a mug on its side) is taken at
its top end: fingers across the axis, the hand leant from straight down towards the object's bottom.
Straight down, a fingertip reaches past the TCP and met the handle of mugs whose handle ends 12.5 mm from
the rim, and the hand, turned upright with the object at the place, pointed sideways, where the Panda's
wrist (link 6) met the table. The carry turns such an object by 90 degrees or more, and at the place the
hand leans as far from the horizontal as it leant from the vertical at the grasp; the wrist often could
not follow (the last joint past its limit, or the sixth below its lower one). So the planner runs the pose
servo of the whole pick and carry for each lean and finger order on the kinematics alone
(``pick_and_carry_margin``: the servo's own twists through eq. (2), as ``recorders.pick`` sends them) and
takes the one that stays furthest from the limits. An IK of the waypoints alone was not enough: the servo's
path between them took the last joint to its limit in 3 of 20 lying held-out mugs whose waypoints all
solved off the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.robot import TCP_OFFSET
from policies.controller import JointSpaceController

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
    # place the hand leans as far from the horizontal. One lean alone left 25 of 100 lying train mugs with a
    # waypoint the IK could not reach off the joints' limits, these four 6; chosen by the servo's rollout, none
    # of 60 lying train mugs had all eight (leans x finger orders) blocked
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
    segment_time: float = 6.0  # s: a waypoint not reached by then means the motion is blocked
    # m above the table (world z = 0, where the arm stands) the arm's links stay in the planner's rollout: a
    # lying mug's grasp whose place took the wrist (link 6) onto the table left the mug 3 mm above its coaster
    table_clearance: float = 0.01
    servo_period: float = 0.01  # s between the servo's twists (the pick's 100 Hz), also in the planner's rollout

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
                carry: tuple[np.ndarray, np.ndarray] | None = None, q0: np.ndarray | None = None) -> np.ndarray:
    """T_world_hand of a grasp of a lying object at its top end (module docstring). Of the leans
    (``lying_tilts_deg``) and the two finger orders, with ``carry`` (the perceived carried keypoint on the table,
    where the carry puts it and where the agent then takes it, world) and ``q0`` (the arm now) the one whose
    pick, carry and place stay furthest from the joints' limits (``pick_and_carry_margin``); without them the
    first lean's order nearest the home orientation."""
    grasps = lying_grasps(T_world_top, config)
    if carry is None or q0 is None:
        return min(grasps[:2], key=lambda T: np.linalg.norm(se3.so3_log(T[:3, :3] @ R_world_hand_home.T)))
    best, best_margin = grasps[0], -np.inf
    for T in grasps:  # a rollout stops once it comes nearer a limit than the best so far
        margin = pick_and_carry_margin(T, q0, carry, config, floor=best_margin)
        if margin > best_margin:
            best, best_margin = T, margin
    return best


def lying_grasps(T_world_top: np.ndarray, config: GraspPlanConfig) -> list[np.ndarray]:
    """T_world_hand of the lying grasp for each lean (``lying_tilts_deg``), each in both finger orders."""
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
    return grasps


def pick_legs(T_grasp: np.ndarray, config: GraspPlanConfig) -> list[tuple[np.ndarray, float]]:
    """The pick's hand poses and speeds: above the grasp, the grasp (where the fingers close), the lift."""
    return [(raised(T_grasp, config.approach), config.free_speed), (T_grasp, config.approach_speed),
            (raised(T_grasp, config.lift), config.approach_speed)]


def carry_legs(T_here: np.ndarray, T_world_start: np.ndarray, config: GraspPlanConfig) -> list[tuple[np.ndarray, float]]:
    """The carry's poses and speeds of the carried keypoint from ``T_here``: up to the transit height, over
    ``T_world_start`` turned to it, down onto it."""
    height = max(T_here[2, 3], T_world_start[2, 3] + config.transit_height)
    return [(se3.make_T(T_here[:3, :3], [*T_here[:2, 3], height]), config.approach_speed),
            (se3.make_T(T_world_start[:3, :3], [*T_world_start[:2, 3], height]), config.free_speed),
            (T_world_start, config.approach_speed)]


def servo_rollout(controller: JointSpaceController, q0: np.ndarray, legs: list[tuple[np.ndarray, float]],
                  config: GraspPlanConfig, floor: float = -np.inf) -> tuple[np.ndarray, float]:
    """The pose servo of the controller's frame through ``legs`` (pose, speed), on the kinematics alone: every
    ``servo_period`` the ramped ``servo_twist`` through eq. (2) with the limit weights, integrated. Returns the
    configuration at the end and the nearest (rad) any joint came to a limit; -inf if a leg was not reached
    within ``segment_time``, as soon as an arm link came within ``table_clearance`` of the table, or a joint
    nearer than ``floor`` to a limit (to skip a worse plan)."""
    q, margin, dt = np.asarray(q0, dtype=float).copy(), np.inf, config.servo_period
    for T_target, speed in legs:
        twist = np.zeros(6)
        for _ in range(int(round(config.segment_time / dt))):
            controller.update(q)
            if controller.lowest_link_point() < config.table_clearance:
                return q, -np.inf
            T = controller.keypoint_in_world()
            if reached(T, T_target, config):
                break
            twist = ramp(servo_twist(T, T_target, speed, config), twist, dt, config)
            qd = controller.twist_to_joint_velocity(controller.keypoint_jacobian(), twist, q)
            q = np.clip(q + dt * qd, controller.q_lower, controller.q_upper)
            margin = min(margin, float(np.min(np.minimum(q - controller.q_lower, controller.q_upper - q))))
            if margin <= floor:
                return q, -np.inf
        else:
            return q, -np.inf
    return q, margin


def pick_and_carry_margin(T_grasp: np.ndarray, q0: np.ndarray, carry: tuple[np.ndarray, np.ndarray, np.ndarray],
                          config: GraspPlanConfig, floor: float = -np.inf) -> float:
    """rad: the nearest any joint comes to a limit in the servo's rollout (``servo_rollout``) of the pick at
    ``T_grasp`` from ``q0``, the carry of the keypoint ``carry[0]`` (world, on the table), held as grasped, to
    ``carry[1]`` and on to ``carry[2]`` (the agent's goal: a grasp whose arm stalled near a limit on the way
    there left a lying mug 3 mm above its coaster); -inf if a leg is not reached (or the rollout came nearer
    than ``floor``)."""
    T_world_tool, T_world_start, T_world_goal = carry
    q, margin = servo_rollout(JointSpaceController(np.eye(4)), q0, pick_legs(T_grasp, config), config, floor)
    if margin == -np.inf:
        return margin
    tool = JointSpaceController(se3.T_inv(T_grasp) @ T_world_tool)
    tool.update(q)
    legs = carry_legs(tool.keypoint_in_world(), T_world_start, config) + [(T_world_goal, config.approach_speed)]
    _, carried = servo_rollout(tool, q, legs, config, floor)
    return min(margin, carried)


def lies(T_world_top: np.ndarray, config: GraspPlanConfig) -> bool:
    return bool(T_world_top[2, 2] < np.cos(np.deg2rad(config.lying_axis_deg)))


def plan_grasp(T_world_top: np.ndarray, R_world_hand_home: np.ndarray, config: GraspPlanConfig,
               carry: tuple[np.ndarray, np.ndarray] | None = None, q0: np.ndarray | None = None) -> np.ndarray:
    """``lying_grasp`` for an object that lies on its side, else ``top_grasp``."""
    if lies(T_world_top, config):
        return lying_grasp(T_world_top, R_world_hand_home, config, carry, q0)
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
