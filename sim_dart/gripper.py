"""The Franka Hand as the simulator runs it, for tasks that pick their object up from the table.

- **Fingers.** Both finger joints are SERVO actuators: DART solves each commanded velocity inside the
  contact LCP, up to the joint's force limit, which is the grasp force. ``close()`` drives them
  together at ``speed`` until they stall on the object and press it with ``force`` each, as the hand's
  ``grasp(width, speed, force)`` does; ``open()`` drives them apart to the joint limit. The real hand
  moves both fingers with one rack; here a servo on the two positions' difference (``coupling``)
  keeps them symmetric, so an off-centre object is pushed to the middle. The URDF makes the second
  finger a mimic joint, but DART's mimic constraint did not follow a servoed first finger (the first
  closed alone and pushed the peg away).
- **Pads.** ``panda_collision.urdf`` models each finger as a capsule: its line contact let a grasped
  box pivot up to 17 degrees in the hand on the lift. The real fingertips are flat pads; each finger
  gets one box (``pad_size``) just inside the capsule's inner face. With them no peg of the built-in
  categories tilted more than 2.3 degrees.
- **The hand's collision** (``dress_hand``). The URDF's capsules are far fatter than the hand: each finger a
  30 mm capsule, the hand a 100 mm one. With them no grasp of a mug lying on its side could pass its handle
  (the finger struck it 18-24 mm outside the body), and the hand's capsule sank into the mug's top. They are
  replaced by boxes around the collision meshes that example-robot-data ships beside the URDF
  (``meshes/collision/hand.stl``, ``finger.stl``; ``HAND_BOXES``, ``FINGER_BOXES``): a fingertip is 17.4 mm
  wide and 16 mm thick, the hand 39-44 mm wide below its top 46 mm.
- **Weld** (``weld_if_pressed``, for tasks that ask for it): once the fingers have stalled on the object, both
  pressing it with enough force, a weld constraint holds it where it is in the hand; ``open()`` removes it.
  It stands in for what the rubber pads' area contact does on the real hand: ODE touches a round peg between
  flat pads at one point per pad, with no torsional friction, so on the lift it swung about the line between
  the two points like a pendulum (2 degrees each way on a 30 mm peg) and slid along the pads.
- **Contact.** ``finger_forces`` is the truth a judge uses: the contact force of each finger on a body.
- **The wrist's load** (``finger_wrench``, or ``Gripper.held_wrench`` while a weld holds the object): what a
  sensor between arm and hand feels of the held object. With a weld the fingers' contacts no longer carry all
  the load, so it is the object's Newton-Euler balance: its momentum's change over the step, less gravity and
  the contacts of everything but the hand on it; and what the hand and the fingers touch themselves.
"""

from __future__ import annotations

from dataclasses import dataclass

import dartpy as dart
import numpy as np

from kpam2_data import se3
from kpam2_data.robot import FINGER_BOXES, FINGER_JOINTS, HAND_BOXES, TCP_OFFSET, link_boxes
from sim_dart.scene import add_shape

FINGER_BODIES = ("panda_leftfinger", "panda_rightfinger")
FINGER_OPEN = 0.04  # m per finger: the joints' upper limit
# The finger frame's z of the capsule's lower sphere centre, at the TCP (panda_collision.urdf).
FINGER_TCP_Z = 0.045
LIMIT_BACKOFF = 1e-6  # m: see Gripper.close


@dataclass(frozen=True)
class GripperConfig:
    force: float = 20.0  # N per finger: the grasp force (the Franka Hand holds 70 N continuously, both together)
    speed: float = 0.05  # m/s per finger while closing or opening
    # 1/s: the servo on the fingers' difference that stands in for the rack; closing at speed, they end at most
    # speed / coupling off centre (0.25 mm)
    coupling: float = 200.0
    pad_size: tuple = (0.018, 0.004, 0.020)  # m: across the finger, thickness, along the finger
    pad_protrusion: float = 0.0005  # m: how far a pad stands out of the capsule's inner face
    pad_friction: float = 1.0  # rubber; DART takes the lower of the two bodies' coefficients
    body_friction: float = 0.5  # the hand's and the fingers' metal and plastic around the pads

    def __post_init__(self):
        if self.force <= 0 or self.speed <= 0 or self.coupling < 0:
            raise ValueError("gripper: force and speed must be positive and coupling not negative")
        if len(self.pad_size) != 3 or min(self.pad_size) <= 0:
            raise ValueError("gripper: pad_size must be three positive lengths")


def pad_centre_height(config: GripperConfig = GripperConfig()) -> float:
    """m along the hand's z to the middle of the pads (their bottom is at the TCP)."""
    return TCP_OFFSET - config.pad_size[2] / 2


def dress_hand(robot: dart.dynamics.Skeleton, config: GripperConfig) -> None:
    """The hand's and the fingers' collision as ``HAND_BOXES`` and ``FINGER_BOXES`` in place of the URDF's
    capsules, and the pads (``add_finger_pads``)."""
    for name, boxes, y_sign in (("panda_hand", HAND_BOXES, 1.0), (FINGER_BODIES[0], FINGER_BOXES, 1.0),
                                (FINGER_BODIES[1], FINGER_BOXES, -1.0)):
        body = robot.getBodyNode(name)
        for node in body.getShapeNodes():
            if node.hasCollisionAspect():
                node.removeCollisionAspect()
        for size, T in link_boxes(boxes, y_sign):
            add_shape(body, dart.dynamics.BoxShape(size), T, config.body_friction)
    add_finger_pads(robot, config)


def add_finger_pads(robot: dart.dynamics.Skeleton, config: GripperConfig) -> None:
    """One flat pad per finger, its face ``pad_protrusion`` inside the gap, its bottom at the TCP's height."""
    x, thick, length = config.pad_size
    for name, side in zip(FINGER_BODIES, (1.0, -1.0)):
        # The capsule's inner face is the finger frame's y = 0 (the left finger's capsule is at +15 mm).
        centre = [0.0, side * (thick / 2 - config.pad_protrusion), FINGER_TCP_Z - length / 2]
        add_shape(robot.getBodyNode(name), dart.dynamics.BoxShape(np.array([x, thick, length])),
                  se3.make_T(None, centre), config.pad_friction)


class Gripper:
    """Both fingers under the servo; call ``apply()`` before every physics step."""

    def __init__(self, robot: dart.dynamics.Skeleton, config: GripperConfig = GripperConfig()):
        self.config = config
        self.joints = [robot.getJoint(name) for name in FINGER_JOINTS]
        self.bodies = [robot.getBodyNode(name) for name in FINGER_BODIES]
        self.hand = robot.getBodyNode("panda_hand")
        for joint in self.joints:
            joint.setActuatorType(dart.dynamics.ActuatorType.SERVO)
            joint.setForceLowerLimit(0, -config.force)
            joint.setForceUpperLimit(0, config.force)
            joint.setLimitEnforcement(True)
        self.direction = 0.0  # -1 closing, +1 opening, 0 holding
        self.weld = None  # (world, constraint, body) while the object is welded to the hand
        self._before = None  # the welded body's COM velocity and angular velocity before the step (world)

    def close(self) -> None:
        # A finger pushed onto its open limit (by the hand's motion: 1e-15 m over it was seen) did not move on
        # any command, and its coupled twin waited for it: the servo and the limit's constraint deadlock. It is
        # put back just inside the limit.
        for joint in self.joints:
            upper = joint.getPositionUpperLimit(0)
            if joint.getPosition(0) >= upper:
                joint.setPosition(0, upper - LIMIT_BACKOFF)
        self.direction = -1.0

    def open(self) -> None:
        if self.weld is not None:
            world, constraint, _ = self.weld
            world.getConstraintSolver().removeConstraint(constraint)
            self.weld = self._before = None
        self.direction = 1.0

    def weld_if_pressed(self, world: dart.simulation.World, hand: dart.dynamics.BodyNode,
                        body: dart.dynamics.BodyNode, min_force: float) -> bool:
        """Weld ``body`` to ``hand`` where it is now if both fingers pressed it with ``min_force`` in the last
        step; False (nothing welded, the object held by friction alone) if either did not."""
        if finger_forces(world, body).min() < min_force:
            return False
        constraint = dart.constraint.WeldJointConstraint(body, hand)
        world.getConstraintSolver().addConstraint(constraint)
        self.weld = (world, constraint, body)
        return True

    @property
    def welded(self) -> bool:
        return self.weld is not None

    def held_wrench(self, T_world_hand: np.ndarray) -> np.ndarray:
        """[f; tau] (hand frame, about its origin) the welded body loads the hand with over the last step (its
        Newton-Euler balance: the momentum's change less gravity and the contacts of every body but the hand's),
        and what the hand and the fingers touch themselves."""
        world, _, body = self.weld
        hand = {"panda_hand", *FINGER_BODIES}
        if self._before is None:
            return finger_wrench(world, T_world_hand)  # no step since the weld
        dt = world.getTimeStep()
        m, com, R = body.getMass(), np.asarray(body.getCOM()), body.getWorldTransform().rotation()
        v0, w0 = self._before
        v1, w1 = np.asarray(body.getCOMLinearVelocity()), np.asarray(body.getAngularVelocity())
        I = R @ body.getInertia().getMoment() @ R.T
        f_env, tau_env = contact_wrench_on(world, body, exclude=hand, about=com)
        f_hand = m * (v1 - v0) / dt - m * np.asarray(world.getGravity()) - f_env
        tau_hand = I @ (w1 - w0) / dt + np.cross(w1, I @ w1) - tau_env
        o, R_hand = T_world_hand[:3, 3], T_world_hand[:3, :3]
        f_load, tau_load = -f_hand, -(tau_hand + np.cross(com - o, f_hand))
        for part in (self.hand, *self.bodies):
            f, tau = contact_wrench_on(world, part, exclude=hand | {body.getName()}, about=o)
            f_load, tau_load = f_load + f, tau_load + tau
        return np.concatenate([R_hand.T @ f_load, R_hand.T @ tau_load])

    def positions(self) -> np.ndarray:
        return np.array([joint.getPosition(0) for joint in self.joints])

    def width(self) -> float:
        """m between the pads, as the hand's encoder reports it."""
        return float(self.positions().sum() - 2 * self.config.pad_protrusion)

    def apply(self) -> None:
        if self.weld is not None:
            body = self.weld[2]
            self._before = (np.asarray(body.getCOMLinearVelocity()).copy(), np.asarray(body.getAngularVelocity()).copy())
        q = self.positions()
        v = self.direction * self.config.speed - self.config.coupling * (q - q[::-1]) / 2
        if self.direction == 0.0:
            v = np.zeros(2)
        for joint, vi in zip(self.joints, v.tolist()):
            joint.setCommand(0, vi)


def judge_held(scene, T_hand_object_closed: np.ndarray, what: str, min_force: float, min_lift: float,
               max_slip: float) -> tuple[str, str] | None:
    """A pick's judge after the lift, on the true state: ``grasp_failed`` unless both fingers press the object
    with ``min_force``, its frame is ``min_lift`` above the table and it moved less than ``max_slip`` in the
    hand since the fingers closed (``T_hand_object_closed``); None: held."""
    T_hand_object = se3.T_inv(scene.hand_in_world()) @ scene.tool_in_world()
    forces = finger_forces(scene.world, scene.tool)
    height = float(scene.tool_in_world()[2, 3])
    slip = float(np.linalg.norm(T_hand_object[:3, 3] - T_hand_object_closed[:3, 3]))
    if forces.min() < min_force:
        return "grasp_failed", f"the fingers press the {what} with {forces[0]:.1f} and {forces[1]:.1f} N after the lift"
    if height < min_lift:
        return "grasp_failed", f"the {what} is {height * 1000:.0f} mm above the table after the lift"
    if slip > max_slip:
        return "grasp_failed", f"the {what} slipped {slip * 1000:.1f} mm in the fingers on the lift"
    return None


def finger_wrench(world: dart.simulation.World, T_world_hand: np.ndarray) -> np.ndarray:
    """[f; tau] (hand frame, about its origin) of every contact force on the fingers in the last step: what a
    wrist sensor between arm and hand feels of a held free object, besides the hand's own weight."""
    o, R = T_world_hand[:3, 3], T_world_hand[:3, :3]
    f, tau = _contact_wrench(world, set(FINGER_BODIES), set(), o)
    return np.concatenate([R.T @ f, R.T @ tau])


def contact_wrench_on(world: dart.simulation.World, body: dart.dynamics.BodyNode, exclude: set[str],
                      about: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(f, tau) world: the last step's contact forces on ``body`` from every body not named in ``exclude``,
    the torque about the point ``about``."""
    return _contact_wrench(world, {body.getName()}, exclude, about)


def _contact_wrench(world: dart.simulation.World, on: set[str], exclude: set[str],
                    about: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(f, tau) world: the last step's contact forces on the bodies named in ``on`` from every other body not
    named in ``exclude``, the torque about the point ``about``."""
    f_total, tau_total = np.zeros(3), np.zeros(3)
    for contact in world.getLastCollisionResult().getContacts():
        a = contact.collisionObject1.getShapeFrame().getBodyNodePtr().getName()
        b = contact.collisionObject2.getShapeFrame().getBodyNodePtr().getName()
        if (a in on) == (b in on) or (b if a in on else a) in exclude:
            continue
        f = np.asarray(contact.force) * (1.0 if a in on else -1.0)  # DART: contact.force acts on object 1
        f_total += f
        tau_total += np.cross(np.asarray(contact.point) - about, f)
    return f_total, tau_total


def finger_forces(world: dart.simulation.World, body: dart.dynamics.BodyNode) -> np.ndarray:
    """N: the magnitude of each finger's (FINGER_BODIES order) summed contact force on ``body`` in the last step."""
    totals = [np.zeros(3) for _ in FINGER_BODIES]
    for contact in world.getLastCollisionResult().getContacts():
        a = contact.collisionObject1.getShapeFrame().getBodyNodePtr()
        b = contact.collisionObject2.getShapeFrame().getBodyNodePtr()
        for i, finger in enumerate(FINGER_BODIES):
            if {a.getName(), b.getName()} == {finger, body.getName()}:
                totals[i] += np.asarray(contact.force)
    return np.array([np.linalg.norm(t) for t in totals])
