"""The simulated robot's own joint servo: what a real arm's firmware does with the commands it accepts.

The arm takes joint-velocity commands (paper Sec. III-E: "if the robot driver accepts joint velocity
commands, we can send qd_desired to the robot directly") and tracks them with a joint impedance servo
at the physics rate, as the Panda's 1 kHz joint impedance controller does: the reference integrates
the command, tau = K (q_ref - q) + D (qd_cmd - qd) + g(q). Its finite stiffness is the arm's own
compliance in contact. K and D are DART joint springs and dampers, integrated implicitly: explicit
damping of the light wrist joints at 1 kHz is unstable; D qd_cmd and g are applied as joint forces. Gravity comes from DART here because this is the simulated hardware, not kpam2's
controller (which uses Pinocchio). It is refreshed at ``gravity_every`` steps: it changes slowly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_dart.scene import Scene

# Franka's example joint impedance gains (franka_ros), N m/rad and N m s/rad.
JOINT_STIFFNESS = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
JOINT_DAMPING = (50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0)


@dataclass
class DriverConfig:
    stiffness: tuple = JOINT_STIFFNESS
    damping: tuple = JOINT_DAMPING
    gravity_every: int = 10  # steps between gravity refreshes (and the force write)
    max_reference_lag: float = 0.05  # rad: the reference never runs further than this from q


class JointVelocityDriver:
    def __init__(self, sim: Scene, config: DriverConfig = DriverConfig()):
        self.sim = sim
        self.K = np.array(config.stiffness)
        self.D = np.array(config.damping)
        self.config = config
        self.dofs = sim.arm_dofs
        self.dt = sim.world.getTimeStep()
        self.q_ref = sim.arm_positions().copy()
        self.qd_cmd = np.zeros(len(self.dofs))
        self.forces = np.zeros(sim.robot.getNumDofs())
        self._gravity = np.zeros(len(self.dofs))
        self._steps = 0
        self.joints = [sim.robot.getJoint(sim.robot.getDof(int(i)).getName()) for i in self.dofs]
        for joint, k, d, q in zip(self.joints, self.K, self.D, self.q_ref):
            joint.setSpringStiffness(0, float(k))
            joint.setDampingCoefficient(0, float(d))
            joint.setRestPosition(0, float(q))
        self._set_rest = [joint.setRestPosition for joint in self.joints]  # bound once: called 7 times a step

    def apply(self) -> None:
        """Compute and set the joint torques for the next physics step."""
        robot = self.sim.robot
        if self._steps % self.config.gravity_every == 0:
            self._gravity = robot.getGravityForces()[self.dofs]
            self._set_feedforward()
        robot.setForces(self.forces)  # DART clears joint forces after every step
        self._steps += 1
        self.q_ref += self.qd_cmd * self.dt
        for set_rest, q_ref in zip(self._set_rest, self.q_ref.tolist()):
            set_rest(0, q_ref)

    def command(self, qd: np.ndarray) -> None:
        """A new joint-velocity command (rad/s), held until the next one."""
        self.qd_cmd = np.asarray(qd, dtype=float)
        q = self.sim.robot.getPositions()[self.dofs]
        lag = self.config.max_reference_lag
        np.clip(self.q_ref, q - lag, q + lag, out=self.q_ref)
        self._set_feedforward()

    def _set_feedforward(self) -> None:
        self.forces[self.dofs] = self.D * self.qd_cmd + self._gravity

    @property
    def tau_cmd(self) -> np.ndarray:
        """What the motors deliver, for the torque sensors (the spring-damper part evaluated explicitly)."""
        robot = self.sim.robot
        q, qd = robot.getPositions()[self.dofs], robot.getVelocities()[self.dofs]
        return self.K * (self.q_ref - q) - self.D * qd + self.D * self.qd_cmd + self._gravity


@dataclass
class TorqueDriverConfig:
    # The arm's own viscous joint friction in torque mode (N m s/rad), a DART joint damper (implicit, so
    # stable on the light wrist joints at 1 kHz). A controller may compensate it; it is part of the arm.
    joint_damping: float = 2.0


class JointTorqueDriver:
    """The arm in torque mode (paper eq. 3, Sec. III-E: "if the robot accepts joint torque commands"): the
    commanded joint torques, gravity included (the controller's own model), are applied as they are,
    held until the next command. No joint springs; the arm's viscous friction stays."""

    def __init__(self, sim: Scene, config: TorqueDriverConfig = TorqueDriverConfig()):
        self.sim = sim
        self.config = config
        self.dofs = sim.arm_dofs
        self.forces = np.zeros(sim.robot.getNumDofs())
        self.tau = np.zeros(len(self.dofs))
        for i in self.dofs:
            joint = sim.robot.getJoint(sim.robot.getDof(int(i)).getName())
            joint.setSpringStiffness(0, 0.0)
            joint.setDampingCoefficient(0, config.joint_damping)
        # Until the first command, hold the arm up: DART's gravity torques (the hardware's own, as at
        # power-on; never the controller's).
        self.command(sim.robot.getGravityForces()[self.dofs])

    def command(self, tau: np.ndarray) -> None:
        """New joint torques (N m), held until the next command."""
        self.tau = np.asarray(tau, dtype=float).copy()
        self.forces[self.dofs] = self.tau

    def apply(self) -> None:
        self.sim.robot.setForces(self.forces)  # DART clears joint forces after every step

    @property
    def tau_cmd(self) -> np.ndarray:
        """What the motors deliver, for the torque sensors."""
        return self.tau
