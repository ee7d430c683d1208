"""Sensors as a real arm has them, each with noise and a per-trial bias drawn from the trial's generator.

- joint encoders: positions (rad) and velocities (rad/s)
- joint torque sensors: measured joint torques (N m), and the external torque estimate the arm reports
  (N m; in simulation the generalized constraint forces on the arm joints, i.e. J^T F_contact)
- a wrist 6-axis F/T sensor between the hand and the tool: the wrench the tool exerts on the hand, tool
  weight included, expressed in the ``ft_sensor`` frame (= the ``panda_hand`` frame) about its origin,
  [fx, fy, fz, tx, ty, tz] in N and N m.
Defaults are of the order of a Panda's encoders and torque sensors and an ATI Mini45.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from sim_dart.gripper import finger_wrench
from sim_dart.scene import Scene


@dataclass(frozen=True)
class SensorNoise:
    joint_position_std: float = 1e-5  # rad
    joint_velocity_std: float = 1e-3  # rad/s
    joint_torque_std: float = 0.05  # N m
    joint_torque_bias: float = 0.2  # N m, max |bias| per joint
    force_std: float = 0.1  # N
    torque_std: float = 0.005  # N m
    force_bias: float = 1.0  # N, max |bias| per axis
    torque_bias: float = 0.05  # N m, max |bias| per axis

    @classmethod
    def off(cls) -> "SensorNoise":
        return cls(*(0.0 for _ in range(8)))


@dataclass
class Reading:
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    tau_ext: np.ndarray
    wrench_wrist: np.ndarray


class Sensors:
    def __init__(self, sim: Scene, noise: SensorNoise, rng: np.random.Generator):
        self.sim, self.noise, self.rng = sim, noise, rng
        n = len(sim.arm_dofs)
        self.tau_bias = rng.uniform(-1, 1, n) * noise.joint_torque_bias
        self.tau_ext_bias = rng.uniform(-1, 1, n) * noise.joint_torque_bias
        self.wrench_bias = np.concatenate([rng.uniform(-1, 1, 3) * noise.force_bias, rng.uniform(-1, 1, 3) * noise.torque_bias])
        self.wrench_std = np.array([noise.force_std] * 3 + [noise.torque_std] * 3)
        self.T_hand_tool = sim.T_hand_tool

    def true_wrist_wrench(self) -> np.ndarray:
        if self.sim.tool_free:  # held by the fingers: their contacts carry the load, or with a weld its balance
            gripper = self.sim.gripper
            if gripper is not None and gripper.welded:
                return gripper.held_wrench(self.sim.hand_in_world())
            return finger_wrench(self.sim.world, self.sim.hand_in_world())
        # DART's body force is [torque; force] that the hand applies to the tool, in the tool frame. The
        # sensor reads the opposite (tool on hand), moved to the sensor (hand) frame.
        f = self.sim.tool.getBodyForce()
        wrench_tool = -np.concatenate([f[3:], f[:3]])
        return se3.transform_wrench(self.T_hand_tool, wrench_tool)

    def true_external_torque(self) -> np.ndarray:
        return self.sim.robot.getConstraintForces()[self.sim.arm_dofs]

    def joint_positions(self, z: np.ndarray | None = None) -> np.ndarray:
        """The encoder reading alone, for the 1 kHz control loop; ``z``: its standard normals, drawn here if None
        (``0 + s z`` is ``rng.normal(0, s)``'s own arithmetic, so both give the same numbers)."""
        dofs = self.sim.arm_dofs
        z = self.rng.standard_normal(len(dofs)) if z is None else z
        return self.sim.robot.getPositions()[dofs] + (0.0 + self.noise.joint_position_std * z)

    def joint_velocities(self, z: np.ndarray | None = None) -> np.ndarray:
        """The joint velocity reading alone, for a 1 kHz torque loop; ``z`` as for ``joint_positions``."""
        dofs = self.sim.arm_dofs
        z = self.rng.standard_normal(len(dofs)) if z is None else z
        return self.sim.robot.getVelocities()[dofs] + (0.0 + self.noise.joint_velocity_std * z)

    def read(self, tau_cmd: np.ndarray) -> Reading:
        n, k = self.noise, len(self.sim.arm_dofs)
        # One draw for every noise of the reading, in the order of its fields: the same numbers as a draw per
        # field (rng.normal(0, s, k) is s times the next k standard normals), a fifth of the calls.
        z = self.rng.standard_normal(4 * k + 6)
        q, qd = self.joint_positions(z[:k]), self.joint_velocities(z[k:2 * k])
        tau_ext_true = self.true_external_torque()
        tau = tau_cmd + tau_ext_true + self.tau_bias + (0.0 + n.joint_torque_std * z[2 * k:3 * k])
        tau_ext = tau_ext_true + self.tau_ext_bias + (0.0 + n.joint_torque_std * z[3 * k:4 * k])
        wrench = self.true_wrist_wrench() + self.wrench_bias + z[4 * k:] * self.wrench_std
        return Reading(q, qd, tau, tau_ext, wrench)

