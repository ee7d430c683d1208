"""The DART world of a peg-hole trial: table, Franka Panda with the peg welded in its hand, and a hole
fixture on the table.

World frame: origin at the robot base on the table top, z up. The table top is z = 0.
Physics: ODE collision detector, 1 ms step, sleeping (deactivation) off. ODE, not Bullet: Bullet keeps
contact points from earlier steps and measures them against a surface's plane extended past its edge, so a
peg lifted above the rim or slid off the chamfer was still pushed by the wall (tests/test_contact_fidelity.py);
ODE places first contact as exactly as Bullet and has no such memory. Its own fault: a tilted cylinder's rim
on a face gets contact points 1.4-3.5 mm from the lowest rim point (a strict xfail in the same tests).
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import dartpy as dart
import numpy as np

from kpam2_data import se3
from kpam2_data.fixture import hole_fixture_boxes, peg_solid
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


def make_peg_body(peg: dart.dynamics.BodyNode, instance: Instance) -> dart.dynamics.ShapeNode:
    """Give ``peg`` (its frame is ``p_peg_end``) the instance's peg solid, friction and mass. Trials call
    it on the body welded in the hand; the contact tests call it on a peg of their own."""
    g = instance.geometry
    kind, size, T_peg_solid = peg_solid(g)
    if kind == "box":
        shape = dart.dynamics.BoxShape(size)
        volume = float(np.prod(size))
    else:
        shape = dart.dynamics.CylinderShape(size[0], size[1])
        volume = np.pi * size[0] ** 2 * size[1]
    node = _add_shape(peg, shape, T_peg_solid, instance.friction, [0.2, 0.4, 0.9])
    mass = float(instance.density * volume)
    inertia = dart.dynamics.Inertia()
    inertia.setMass(mass)
    inertia.setLocalCOM(np.array([0.0, 0.0, g["peg_length"] / 2.0]))
    inertia.setMoment(shape.computeInertia(mass))
    peg.setInertia(inertia)
    return node


def build_fixture(instance: Instance, T_world_hole: np.ndarray) -> tuple[dart.dynamics.Skeleton, dart.dynamics.BodyNode]:
    """The hole fixture of an instance as a static skeleton with its frame at ``T_world_hole``
    (``p_hole_top``): one body welded to the world, one box shape per box of ``hole_fixture_boxes``.
    Trials and the contact tests both build it here."""
    fixture, fixture_body = _static_skeleton("hole_fixture", T_world_hole)
    for size, T_fixture_box in hole_fixture_boxes(instance.geometry):
        _add_shape(fixture_body, dart.dynamics.BoxShape(size), T_fixture_box, instance.friction, [0.8, 0.3, 0.3])
    return fixture, fixture_body


def make_world(name: str = "kpam2_peg_hole") -> dart.simulation.World:
    """An empty world with the trials' physics settings: time step, gravity, collision detector, no sleeping."""
    world = dart.simulation.World(name)
    world.setTimeStep(TIME_STEP)
    world.setGravity(np.array([0.0, 0.0, -9.81]))
    world.getConstraintSolver().setCollisionDetector(dart.collision.OdeCollisionDetector())
    _disable_sleeping(world)
    return world


def build_world(instance: Instance, T_world_hole: np.ndarray, T_hand_peg: np.ndarray, q_arm: np.ndarray) -> PegHoleWorld:
    world = make_world()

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
    weld, peg = hand.createWeldJointAndBodyNodePair()
    weld.setName("hand_to_peg")
    weld.setTransformFromParentBodyNode(_iso(T_hand_peg))
    peg.setName("peg")
    make_peg_body(peg, instance)

    fixture, fixture_body = build_fixture(instance, T_world_hole)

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
