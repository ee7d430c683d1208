"""The DART scene every task shares: the table, the Franka Panda and a tool welded in its hand.

World frame: origin at the robot base on the table top, z up. The table top is z = 0.
Physics: ODE collision detector, 1 ms step, sleeping (deactivation) off. ODE, not Bullet: Bullet keeps
contact points from earlier steps and measures them against a surface's plane extended past its edge, so a
peg lifted above the rim or slid off the chamfer was still pushed by the wall (tests/test_contact_fidelity.py);
ODE places first contact as exactly as Bullet and has no such memory. Its own fault: a tilted cylinder's rim
on a face gets contact points 1.4-3.5 mm from the lowest rim point (a strict xfail in the same tests).

The wiping task's world uses DART's own collision detector instead: with ODE's, a felt box resting on
the board box was dropped from ODE's broadphase in mid-stroke (trial seed 1, index 7 of the erasers, at
9.00 s: no contact in the world while a group of the two shapes alone found 4) and sank through the
board; DART's finds it there and in every wiping trial looked at. Its own fault: it misses most
cylinder-box contacts (the Panda's cylinders against the board), which a wiping trial does not need.

A task (``sim_dart.tasks``) gives the tool's shapes and its static bodies (fixture, board) and gets a
``Scene`` back; the joint servo (``sim_dart.driver``) and the sensors (``sim_dart.sensors``) work on any scene.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass, field
from typing import Callable

import dartpy as dart
import numpy as np

from kpam2_data import se3
from kpam2_data.robot import ARM_JOINTS, FINGER_OPENING, HAND_FRAME, example_robot_data_share, panda_urdf_path

TIME_STEP = 1e-3
TINY_MASS = 1e-7  # kg, for the URDF's massless frames (DART warns they can crash the solver); small enough
# that the controller's massless model of them agrees with the simulator to 2e-6 N m
TABLE_SIZE = (1.2, 1.2, 0.05)
TABLE_CENTER_XY = (0.35, 0.0)


def iso(T: np.ndarray) -> dart.math.Isometry3:
    out = dart.math.Isometry3()
    out.set_matrix(np.asarray(T, dtype=float))
    return out


def add_shape(body: dart.dynamics.BodyNode, shape, T_body_shape: np.ndarray, friction: float, color=None):
    node = body.createShapeNode(shape)
    node.setRelativeTransform(iso(T_body_shape))
    visual = node.createVisualAspect()
    if color is not None:
        visual.setColor(np.asarray(color, dtype=float))
    node.createCollisionAspect()
    node.createDynamicsAspect().setFrictionCoeff(friction)
    return node


def static_skeleton(name: str, T_world_body: np.ndarray) -> tuple[dart.dynamics.Skeleton, dart.dynamics.BodyNode]:
    skel = dart.dynamics.Skeleton(name)
    joint, body = skel.createWeldJointAndBodyNodePair()
    joint.setTransformFromParentBodyNode(iso(T_world_body))
    body.setName(name)
    return skel, body


@dataclass
class Scene:
    world: dart.simulation.World
    robot: dart.dynamics.Skeleton
    hand: dart.dynamics.BodyNode
    tool: dart.dynamics.BodyNode  # welded in the hand; its frame is the task's first tool keypoint
    arm_dofs: np.ndarray  # indices of panda_joint1..7 in the robot's dofs
    T_hand_tool: np.ndarray  # true grasp: pose of the tool body frame in the hand frame
    table_body: dart.dynamics.BodyNode
    statics: dict[str, dart.dynamics.BodyNode] = field(default_factory=dict)  # the task's static bodies by name
    tool_free: bool = False  # the tool is a free body (held by the fingers, or lying on the table), not welded
    gripper: object = None  # sim_dart.gripper.Gripper where the fingers are servoed: applied before every step

    def step(self) -> None:
        if self.gripper is not None:
            self.gripper.apply()
        self.world.step()

    @property
    def time(self) -> float:
        return self.world.getTime()

    def arm_positions(self) -> np.ndarray:
        return self.robot.getPositions()[self.arm_dofs]

    def arm_velocities(self) -> np.ndarray:
        return self.robot.getVelocities()[self.arm_dofs]

    def tool_in_world(self) -> np.ndarray:
        return self.tool.getWorldTransform().matrix()

    def hand_in_world(self) -> np.ndarray:
        return self.hand.getWorldTransform().matrix()


@contextlib.contextmanager
def quiet_stderr():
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


def load_panda() -> dart.dynamics.Skeleton:
    loader = dart.utils.DartLoader()
    loader.addPackageDirectory("example-robot-data", str(example_robot_data_share() / "example-robot-data"))
    options = loader.getOptions()
    options.mDefaultRootJointType = dart.utils.DartLoaderRootJointType.FIXED
    loader.setOptions(options)
    with quiet_stderr():  # DART warns about the URDF's massless frames; they get a mass just below
        robot = loader.parseSkeleton(str(panda_urdf_path()))
    if robot is None:
        raise RuntimeError(f"DART could not load {panda_urdf_path()}")
    robot.setName("panda")
    for body in robot.getBodyNodes():
        if body.getMass() <= 0.0:
            body.setMass(TINY_MASS)
    return robot


DETECTORS = {"ode": dart.collision.OdeCollisionDetector, "dart": dart.collision.DARTCollisionDetector}


def make_world(name: str = "kpam2_peg_hole", detector: str = "ode") -> dart.simulation.World:
    """An empty world with the trials' physics settings: time step, gravity, collision detector, no sleeping."""
    world = dart.simulation.World(name)
    world.setTimeStep(TIME_STEP)
    world.setGravity(np.array([0.0, 0.0, -9.81]))
    world.getConstraintSolver().setCollisionDetector(DETECTORS[detector]())
    _disable_sleeping(world)
    return world


def _robot_at(q_arm: np.ndarray, finger_opening=FINGER_OPENING) -> tuple[dart.dynamics.Skeleton, np.ndarray]:
    """The Panda at ``q_arm``, its fingers at ``finger_opening`` (m per finger, or one per finger)."""
    robot = load_panda()
    names = [robot.getDof(i).getName() for i in range(robot.getNumDofs())]
    arm_dofs = np.array([names.index(j) for j in ARM_JOINTS])
    for name in names:
        joint = robot.getJoint(name)
        if name in ARM_JOINTS:
            joint.setLimitEnforcement(True)
        else:
            # The fingers hold the tool: locked at the grasp opening (a pick's gripper servoes them instead).
            joint.setActuatorType(dart.dynamics.ActuatorType.LOCKED)
    q = robot.getPositions()
    q[arm_dofs] = q_arm
    fingers = [i for i, name in enumerate(names) if name not in ARM_JOINTS]
    q[fingers] = np.broadcast_to(np.asarray(finger_opening, dtype=float), len(fingers))
    robot.setPositions(q)
    robot.setVelocities(np.zeros(robot.getNumDofs()))
    return robot, arm_dofs


StaticBuilder = Callable[[], tuple[dart.dynamics.Skeleton, dart.dynamics.BodyNode]]


def build_scene(q_arm: np.ndarray, T_hand_tool: np.ndarray, tool_name: str,
                make_tool: Callable[[dart.dynamics.BodyNode], object],
                statics: dict[str, StaticBuilder], world_name: str = "kpam2_peg_hole", detector: str = "ode",
                finger_opening=FINGER_OPENING,
                dress_robot: Callable[[dart.dynamics.Skeleton], None] | None = None) -> Scene:
    """Table, Panda at ``q_arm`` (fingers locked at ``finger_opening``, then ``dress_robot`` applied, as a
    pick's finger pads), the tool body ``tool_name`` welded at ``T_hand_tool`` and given its shapes by
    ``make_tool(body)``, and the task's static skeletons (each builder returns the skeleton and its
    body), in that order. The static bodies never collide with the table they stand on."""
    robot, arm_dofs = _robot_at(q_arm, finger_opening)
    if dress_robot is not None:
        dress_robot(robot)
    hand = robot.getBodyNode(HAND_FRAME)
    weld, tool = hand.createWeldJointAndBodyNodePair()
    weld.setName(f"hand_to_{tool_name}")
    weld.setTransformFromParentBodyNode(iso(T_hand_tool))
    tool.setName(tool_name)
    make_tool(tool)
    world, table_body, bodies = _assemble(world_name, detector, robot, statics)
    return Scene(world, robot, hand, tool, arm_dofs, np.asarray(T_hand_tool), table_body, bodies)


def build_free_object_scene(q_arm: np.ndarray, object_name: str, make_object: Callable[[dart.dynamics.BodyNode], object],
                            T_world_object: np.ndarray, statics: dict[str, StaticBuilder], world_name: str,
                            detector: str, dress_robot: Callable[[dart.dynamics.Skeleton], None]) -> Scene:
    """The world of a pick: the object a free body at ``T_world_object`` (``Scene.tool`` is that body, with
    ``T_hand_tool`` unknown: the identity), the fingers open, and the robot as ``dress_robot`` leaves it."""
    robot, arm_dofs = _robot_at(q_arm, 0.04)
    dress_robot(robot)
    skel = dart.dynamics.Skeleton(object_name)
    joint, body = skel.createFreeJointAndBodyNodePair()
    body.setName(object_name)
    make_object(body)
    joint.setPositions(dart.dynamics.FreeJoint.convertToPositions(iso(T_world_object)))
    world, table_body, bodies = _assemble(world_name, detector, robot, statics, (skel,))
    return Scene(world, robot, robot.getBodyNode(HAND_FRAME), body, arm_dofs, np.eye(4), table_body, bodies, tool_free=True)


def _assemble(world_name: str, detector: str, robot: dart.dynamics.Skeleton, statics: dict[str, StaticBuilder],
              free: tuple = ()) -> tuple[dart.simulation.World, dart.dynamics.BodyNode, dict[str, dart.dynamics.BodyNode]]:
    world = make_world(world_name, detector)
    table, table_body = static_skeleton("table", se3.make_T(None, [TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], -TABLE_SIZE[2] / 2]))
    add_shape(table_body, dart.dynamics.BoxShape(np.array(TABLE_SIZE)), np.eye(4), 0.5, [0.6, 0.5, 0.4])
    built = {name: build() for name, build in statics.items()}
    for skel in (table, robot, *(skel for skel, _ in built.values()), *free):
        world.addSkeleton(skel)
    # The robot base stands on the table; those two never need contact.
    collision_filter = world.getConstraintSolver().getCollisionOption().collisionFilter
    for base_link in ("panda_link0", "panda_link1"):
        collision_filter.addBodyNodePairToBlackList(robot.getBodyNode(base_link), table_body)
    for _, body in built.values():
        collision_filter.addBodyNodePairToBlackList(body, table_body)
    return world, table_body, {name: body for name, (_, body) in built.items()}


def _disable_sleeping(world: dart.simulation.World) -> None:
    options = world.getDeactivationOptions()
    options.mEnabled = False
    world.setDeactivationOptions(options)
