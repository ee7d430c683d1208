"""The joint-space controller (paper Sec. III-E), in Pinocchio only, so it runs unchanged on a real arm.

The grasped peg is treated as part of the robot ("static w.r.t. the gripper"): the oriented keypoint
``p_peg_end`` becomes a Pinocchio frame on the last joint, so its Jacobian is the robot's own.
Jacobians are LOCAL_WORLD_ALIGNED: the rows give the keypoint's linear and angular velocity
[v; w] at the keypoint, in world axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin

from kpam2_data import se3
from kpam2_data.small_linalg import solve
from kpam2_data.robot import ARM_JOINTS, FINGER_JOINTS, FINGER_OPENING, HAND_FRAME, example_robot_data_share, panda_urdf_path

KEYPOINT_FRAME = "p_peg_end"


@dataclass(frozen=True)
class ControllerConfig:
    dls_damping: float = 0.02  # lambda of eq. (2), in the units of J (m, rad)
    max_joint_velocity: float = 1.0  # rad/s, per joint; commands are scaled down uniformly beyond it
    # rad: a joint closer than this to a limit weighs 1 + limit_weight (1/distance - 1/limit_zone)^2 in eq. (2)'s
    # norm (90 at 0.1 rad), so the arm's redundant dof takes over its motion (the weighted least norm of
    # Chan and Dubey). A square peg's start pose with panda_joint7 0.11 rad from its limit reached it 0.8 s into
    # the search's tilt.
    limit_zone: float = 0.3
    limit_weight: float = 2.0  # rad^2


def load_arm_model() -> pin.Model:
    """The Panda of example-robot-data with the fingers locked: 7 dofs, panda_joint1..7."""
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    lock = [full.getJointId(j) for j in FINGER_JOINTS]
    q_ref = pin.neutral(full)
    for j in lock:
        q_ref[full.joints[j].idx_q] = FINGER_OPENING
    model = pin.buildReducedModel(full, lock, q_ref)
    assert tuple(model.names[1:]) == ARM_JOINTS, model.names
    return model


@lru_cache(maxsize=1)
def arm_link_spheres() -> tuple[tuple[int, np.ndarray, float], ...]:
    """(joint id in ``load_arm_model``'s model, centre in the joint's frame, radius) of the end spheres of the
    arm links' collision capsules (panda_link2..7 of the URDF, the shapes the simulator collides too): a
    capsule's lowest point is one of its spheres'. Link 1 stands on the base (it turns about the vertical
    only); the hand and the fingers go to the table to grasp."""
    urdf = str(panda_urdf_path())
    model = pin.buildModelFromUrdf(urdf)
    geom = pin.buildGeomFromUrdf(model, urdf, pin.COLLISION, package_dirs=[str(example_robot_data_share())])
    links = {f"panda_link{k}" for k in range(2, 8)}
    # the arm model's joints are ARM_JOINTS in order from id 1 (load_arm_model asserts it)
    return tuple((1 + ARM_JOINTS.index(model.names[obj.parentJoint]), np.array(obj.placement.translation), float(obj.geometry.radius))
                 for obj in geom.geometryObjects
                 if model.frames[obj.parentFrame].name in links and type(obj.geometry).__name__ == "Sphere")


class JointSpaceController:
    def __init__(self, T_hand_keypoint: np.ndarray, payload_mass: float = 0.0,
                 T_hand_payload_com: np.ndarray | None = None, config: ControllerConfig = ControllerConfig()):
        self.config = config
        self.model = load_arm_model()
        hand = self.model.getFrameId(HAND_FRAME)
        parent_joint = self.model.frames[hand].parentJoint
        T_joint_hand = self.model.frames[hand].placement
        if payload_mass > 0:
            com = np.zeros(3) if T_hand_payload_com is None else T_hand_payload_com[:3, 3]
            com_in_joint = T_joint_hand.act(com)
            inertia = pin.Inertia(payload_mass, com_in_joint, np.eye(3) * 1e-6)
            self.model.appendBodyToJoint(parent_joint, inertia, pin.SE3.Identity())
        placement = T_joint_hand * pin.SE3(T_hand_keypoint[:3, :3], T_hand_keypoint[:3, 3])
        self.keypoint_frame = self.model.addFrame(
            pin.Frame(KEYPOINT_FRAME, parent_joint, placement, pin.FrameType.OP_FRAME))
        self.hand_frame = hand
        self.data = self.model.createData()
        self.q_lower = self.model.lowerPositionLimit.copy()
        self.q_upper = self.model.upperPositionLimit.copy()
        self._damping_6 = self.config.dls_damping**2 * np.eye(6)  # lambda^2 I of eq. (2)

    # --- kinematics -------------------------------------------------------------------------------
    def update(self, q: np.ndarray) -> None:
        """Forward kinematics and the keypoint Jacobian at q; call once per control tick."""
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)

    def keypoint_in_world(self) -> np.ndarray:
        return self.data.oMf[self.keypoint_frame].homogeneous

    def hand_in_world(self) -> np.ndarray:
        return self.data.oMf[self.hand_frame].homogeneous

    def keypoint_jacobian(self) -> np.ndarray:
        return pin.getFrameJacobian(self.model, self.data, self.keypoint_frame, pin.LOCAL_WORLD_ALIGNED)

    def lowest_link_point(self) -> float:
        """m: the world z of the lowest point of the arm links' collision capsules (``arm_link_spheres``) at the
        configuration of the last ``update`` (the planner's rollout asks every step)."""
        return min(self.data.oMi[joint].act(centre)[2] - radius for joint, centre, radius in arm_link_spheres())

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q)

    # --- eq. (2), (3), (1) ------------------------------------------------------------------------
    def twist_to_joint_velocity(self, J: np.ndarray, twist_world: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """Eq. (2): argmin |J qd - v|^2 + lambda^2 |qd|_W^2, solved in closed form (damped least squares).
        W is the identity unless ``q`` is given and a joint is within ``limit_zone`` of a limit."""
        w_inv = None if q is None else self.limit_weights_inv(q)
        JW = J if w_inv is None else J * w_inv  # J W^-1
        qd = JW.T @ solve(JW @ J.T + self._damping_6, twist_world)
        peak = np.abs(qd).max()
        if peak > self.config.max_joint_velocity:
            qd *= self.config.max_joint_velocity / peak
        return qd

    def limit_weights_inv(self, q: np.ndarray) -> np.ndarray | None:
        """1 / W's diagonal of eq. (2) at ``q``, or None where every joint is clear of its limits."""
        distance = np.minimum(q - self.q_lower, self.q_upper - q)
        near = distance < self.config.limit_zone
        if not near.any():
            return None
        excess = 1.0 / np.maximum(distance, 1e-9) - 1.0 / self.config.limit_zone
        return np.where(near, 1.0 / (1.0 + self.config.limit_weight * excess**2), 1.0)

    def wrench_to_torque(self, J: np.ndarray, wrench_world: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Eq. (3): tau = J^T F + g."""
        return J.T @ wrench_world + self.gravity(q)

    def ik(self, q0: np.ndarray, T_world_target: np.ndarray, iters: int = 200, tol: float = 1e-6) -> tuple[np.ndarray, bool]:
        """Closed-loop IK of the keypoint frame to a target pose (the kinematic pick-and-place pre-step)."""
        q = q0.copy()
        target = pin.SE3(T_world_target[:3, :3], T_world_target[:3, 3])
        for _ in range(iters):
            self.update(q)
            current = self.data.oMf[self.keypoint_frame]
            err = np.concatenate([target.translation - current.translation,
                                  se3.so3_log(target.rotation @ current.rotation.T)])
            if np.linalg.norm(err) < tol:
                return q, True
            dq = self.twist_to_joint_velocity(self.keypoint_jacobian(), err)
            q = np.clip(q + dq, self.q_lower, self.q_upper)
        return q, False


@dataclass(frozen=True)
class ImpedanceConfig:
    """Gains of the keypoint impedance for torque mode, on the keypoint's own axes: translation x, y, z
    (N/m, N s/m) and rotation about x, y, z (N m/rad, N m s/rad)."""

    stiffness: tuple = (1000.0, 1000.0, 800.0, 15.0, 15.0, 20.0)
    damping: tuple = (100.0, 100.0, 100.0, 0.8, 0.8, 0.8)
    # With a wrench commanded the rotations about the other axes than the force's go soft, so a flat tool
    # face conforms to the surface it presses (about x, y; the force along z).
    hybrid_rotational_stiffness: tuple = (1.5, 1.5, 20.0)
    # ...and their damping rises, so the face turns flat slowly: with 0.8 a felt turned flat by its force
    # landed its whole face at once and the wrist read 64 N for a tick.
    hybrid_rotational_damping: tuple = (3.0, 3.0, 0.8)
    # N s/m on a force axis, towards the commanded twist along it: a damping servo that stalls against a
    # surface at damping x speed, 1.8 N at a 3 mm/s touch (200 N s/m stalled at 0.6 N, under a 1 N touch threshold)
    wrench_axis_damping: float = 600.0
    posture_stiffness: float = 10.0  # N m/rad, null space, towards the configuration at start
    posture_damping: float = 0.5  # N m s/rad, null space
    friction_compensation: float = 2.0  # N m s/rad: the arm's viscous joint friction, fed forward along the reference


class KeypointImpedance:
    """Eq. (3), hybrid: tau = J^T F + g(q) + null-space posture + friction feed-forward, every physics step.

    The agent's twist is integrated into a reference pose of the keypoint; F is the impedance towards it
    on the keypoint's axes, and on the axes it names (``wrench_axes``, the keypoint's own force axes) the
    commanded wrench plus a damping towards the twist instead. Without a wrench it is a pure impedance.
    Runs on Pinocchio alone (``JointSpaceController``), like the velocity interface."""

    def __init__(self, controller: JointSpaceController, dt: float, config: ImpedanceConfig = ImpedanceConfig()):
        self.c, self.config, self.dt = controller, config, dt
        self.K, self.D = np.array(config.stiffness, dtype=float), np.array(config.damping, dtype=float)
        self.twist = np.zeros(6)
        self.wrench: np.ndarray | None = None
        self.wrench_axes: tuple[int, ...] = ()
        self.T_ref: np.ndarray | None = None
        self.q0: np.ndarray | None = None

    def reset(self, q: np.ndarray) -> None:
        """Hold the keypoint where it is and the posture at ``q``."""
        self.c.update(q)
        self.T_ref = self.c.keypoint_in_world().copy()
        self.q0 = np.array(q, dtype=float)

    def command(self, twist_world: np.ndarray, wrench_world: np.ndarray | None = None, wrench_axes: tuple[int, ...] = ()) -> None:
        """The agent's twist (and the wrench the tool is to apply, world axes), held until the next."""
        self.twist = np.asarray(twist_world, dtype=float)
        self.wrench = None if wrench_world is None else np.asarray(wrench_world, dtype=float)
        self.wrench_axes = tuple(wrench_axes) if wrench_world is not None else ()

    def torque(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        c = self.c
        c.update(q)
        T, J = c.keypoint_in_world(), c.keypoint_jacobian()
        R = T[:3, :3]
        self.T_ref[:3, 3] += self.twist[:3] * self.dt
        self.T_ref[:3, :3] = se3.so3_exp(self.twist[3:] * self.dt) @ self.T_ref[:3, :3]
        # Error and velocity error on the keypoint's own axes.
        err = np.concatenate([R.T @ (self.T_ref[:3, 3] - T[:3, 3]), R.T @ se3.so3_log(self.T_ref[:3, :3] @ R.T)])
        dv = se3.rotate_6(R.T, self.twist - J @ qd)
        K, D = self.K.copy(), self.D.copy()
        if self.wrench_axes:
            K[3:], D[3:] = self.config.hybrid_rotational_stiffness, self.config.hybrid_rotational_damping
        F = K * err + D * dv
        if self.wrench_axes:
            w = se3.rotate_6(R.T, self.wrench)
            for a in self.wrench_axes:
                F[a] = w[a] + self.config.wrench_axis_damping * dv[a]
                self.T_ref[:3, 3] -= R[:, a] * err[a]  # the reference follows along a force axis: no wind-up
        F_world = se3.rotate_6(R, F)
        JJt = J @ J.T + self.c.config.dls_damping ** 2 * np.eye(6)
        J_pinv = J.T @ np.linalg.inv(JJt)
        null = np.eye(len(q)) - J.T @ J_pinv.T
        posture = self.config.posture_stiffness * (self.q0 - q) - self.config.posture_damping * qd
        qd_ref = J_pinv @ self.twist
        return c.wrench_to_torque(J, F_world, q) + null @ posture + self.config.friction_compensation * qd_ref
