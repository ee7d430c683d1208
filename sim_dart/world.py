"""The DART world of a peg-hole trial: table, Franka Panda with the peg welded in its hand, and a hole
fixture on the table.

World frame: origin at the robot base on the table top, z up. The table top is z = 0.
Physics: Bullet collision detector, 1 ms step, sleeping (deactivation) off.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import dartpy as dart
import numpy as np

from kpam2_data import se3
from kpam2_data.robot import ARM_JOINTS, FINGER_OPENING, HAND_FRAME, example_robot_data_share, panda_urdf_path
from sim_dart.objects import Instance

TIME_STEP = 1e-3
TINY_MASS = 1e-7  # kg, for the URDF's massless frames (DART warns they can crash the solver); small enough
# that the controller's massless model of them agrees with the simulator to 2e-6 N m
TABLE_SIZE = (1.2, 1.2, 0.05)
TABLE_CENTER_XY = (0.35, 0.0)


def _iso(T: np.ndarray) -> dart.math.Isometry3:
    iso = dart.math.Isometry3()
    iso.set_matrix(np.asarray(T, dtype=float))
    return iso


def _add_shape(body: dart.dynamics.BodyNode, shape, T_body_shape: np.ndarray, friction: float, color=None):
    node = body.createShapeNode(shape)
    node.setRelativeTransform(_iso(T_body_shape))
    visual = node.createVisualAspect()
    if color is not None:
        visual.setColor(np.asarray(color, dtype=float))
    node.createCollisionAspect()
    node.createDynamicsAspect().setFrictionCoeff(friction)
    return node


def _static_skeleton(name: str, T_world_body: np.ndarray) -> tuple[dart.dynamics.Skeleton, dart.dynamics.BodyNode]:
    skel = dart.dynamics.Skeleton(name)
    joint, body = skel.createWeldJointAndBodyNodePair()
    joint.setTransformFromParentBodyNode(_iso(T_world_body))
    body.setName(name)
    return skel, body


ROUND_SEGMENTS = 24  # a round hole is a polygon of this many wall boxes


def _chamfer_plate(e_out: np.ndarray, inner: float, chamfer: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """A plate whose face is the 45-degree slope rising from ``inner`` (at depth ``chamfer``) to
    ``inner + chamfer`` (at the top), outwards along the horizontal unit vector ``e_out``."""
    z = np.array([0.0, 0.0, 1.0])
    slope, normal = (e_out + z) / np.sqrt(2), (z - e_out) / np.sqrt(2)
    mid = e_out * (inner + chamfer / 2.0) - z * chamfer / 2.0
    R = np.stack([slope, se3.cross(z, e_out), normal], axis=1)
    # Thickness ``chamfer`` covers the triangle behind the slope.
    return np.array([chamfer * np.sqrt(2), width, chamfer]), se3.make_T(R, mid - normal * chamfer / 2.0)


def hole_fixture_boxes(instance: Instance) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes (size, T_fixture_box) that make the fixture: a plate of thickness ``depth`` on the table with
    the hole through it and, when the instance has one, a 45-degree chamfer at the rim. The fixture
    frame is ``p_hole_top``: centred on the opening, at the top surface, z up. Below the chamfer the
    walls are at the hole's size; beside the chamfer they stand back by ``chamfer``."""
    g = instance.geometry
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
        for lo, hi, grow in bands:
            inner = r + grow
            thick = outer / 2.0 - inner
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


@dataclass
class PegHoleWorld:
    world: dart.simulation.World
    robot: dart.dynamics.Skeleton
    hand: dart.dynamics.BodyNode
    peg: dart.dynamics.BodyNode
    fixture: dart.dynamics.Skeleton
    arm_dofs: np.ndarray  # indices of panda_joint1..7 in the robot's dofs
    T_hand_peg: np.ndarray  # true grasp: pose of p_peg_end (the peg body frame) in the hand frame
    T_world_hole: np.ndarray  # true p_hole_top

    def step(self) -> None:
        self.world.step()

    @property
    def time(self) -> float:
        return self.world.getTime()

    def arm_positions(self) -> np.ndarray:
        return self.robot.getPositions()[self.arm_dofs]

    def arm_velocities(self) -> np.ndarray:
        return self.robot.getVelocities()[self.arm_dofs]

    def peg_end_in_world(self) -> np.ndarray:
        return self.peg.getWorldTransform().matrix()

    def hand_in_world(self) -> np.ndarray:
        return self.hand.getWorldTransform().matrix()


@contextlib.contextmanager
def _quiet_stderr():
    """Silence DART's C++ warnings (written straight to file descriptor 2)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _load_panda() -> dart.dynamics.Skeleton:
    loader = dart.utils.DartLoader()
    loader.addPackageDirectory("example-robot-data", str(example_robot_data_share() / "example-robot-data"))
    options = loader.getOptions()
    options.mDefaultRootJointType = dart.utils.DartLoaderRootJointType.FIXED
    loader.setOptions(options)
    with _quiet_stderr():  # DART warns about the URDF's massless frames; they get a mass just below
        robot = loader.parseSkeleton(str(panda_urdf_path()))
    if robot is None:
        raise RuntimeError(f"DART could not load {panda_urdf_path()}")
    robot.setName("panda")
    for body in robot.getBodyNodes():
        if body.getMass() <= 0.0:
            body.setMass(TINY_MASS)
    return robot


def build_world(instance: Instance, T_world_hole: np.ndarray, T_hand_peg: np.ndarray, q_arm: np.ndarray) -> PegHoleWorld:
    world = dart.simulation.World("kpam2_peg_hole")
    world.setTimeStep(TIME_STEP)
    world.setGravity(np.array([0.0, 0.0, -9.81]))
    world.getConstraintSolver().setCollisionDetector(dart.collision.BulletCollisionDetector())
    _disable_sleeping(world)

    table, table_body = _static_skeleton("table", se3.make_T(None, [TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], -TABLE_SIZE[2] / 2]))
    _add_shape(table_body, dart.dynamics.BoxShape(np.array(TABLE_SIZE)), np.eye(4), 0.5, [0.6, 0.5, 0.4])

    robot = _load_panda()
    names = [robot.getDof(i).getName() for i in range(robot.getNumDofs())]
    arm_dofs = np.array([names.index(j) for j in ARM_JOINTS])
    for name in names:
        joint = robot.getJoint(name)
        if name in ARM_JOINTS:
            joint.setLimitEnforcement(True)
        else:
            # The fingers hold the peg: locked at the grasp opening.
            joint.setActuatorType(dart.dynamics.ActuatorType.LOCKED)
    q = robot.getPositions()
    q[arm_dofs] = q_arm
    for i, name in enumerate(names):
        if name not in ARM_JOINTS:
            q[i] = FINGER_OPENING
    robot.setPositions(q)
    robot.setVelocities(np.zeros(robot.getNumDofs()))

    hand = robot.getBodyNode(HAND_FRAME)
    g = instance.geometry
    weld, peg = hand.createWeldJointAndBodyNodePair()
    weld.setName("hand_to_peg")
    weld.setTransformFromParentBodyNode(_iso(T_hand_peg))
    peg.setName("peg")
    length = g["peg_length"]
    if g["shape"] in ("square", "rect"):
        shape = dart.dynamics.BoxShape(np.array([g["peg_x"], g["peg_y"], length]))
        volume = g["peg_x"] * g["peg_y"] * length
    else:
        shape = dart.dynamics.CylinderShape(g["peg_d"] / 2.0, length)
        volume = np.pi * (g["peg_d"] / 2.0) ** 2 * length
    _add_shape(peg, shape, se3.make_T(None, [0.0, 0.0, length / 2.0]), instance.friction, [0.2, 0.4, 0.9])
    mass = float(instance.density * volume)
    inertia = dart.dynamics.Inertia()
    inertia.setMass(mass)
    inertia.setLocalCOM(np.array([0.0, 0.0, length / 2.0]))
    inertia.setMoment(shape.computeInertia(mass))
    peg.setInertia(inertia)

    fixture, fixture_body = _static_skeleton("hole_fixture", T_world_hole)
    for size, T_fixture_box in hole_fixture_boxes(instance):
        _add_shape(fixture_body, dart.dynamics.BoxShape(size), T_fixture_box, instance.friction, [0.8, 0.3, 0.3])

    for skel in (table, robot, fixture):
        world.addSkeleton(skel)
    # The robot base stands on the table; those two never need contact.
    collision_filter = world.getConstraintSolver().getCollisionOption().collisionFilter
    for base_link in ("panda_link0", "panda_link1"):
        collision_filter.addBodyNodePairToBlackList(robot.getBodyNode(base_link), table_body)
    collision_filter.addBodyNodePairToBlackList(fixture_body, table_body)
    return PegHoleWorld(world, robot, hand, peg, fixture, arm_dofs, T_hand_peg, T_world_hole)


def _disable_sleeping(world: dart.simulation.World) -> None:
    options = world.getDeactivationOptions()
    options.mEnabled = False
    world.setDeactivationOptions(options)
