"""How the agent's keypoint action reaches the simulated arm, per action kind of the task's spec.

- ``twist``: the joint-velocity interface (paper eq. 2): every ``relinearize_every`` physics steps the
  damped least-squares joint velocity of the twist goes to the arm's joint servo.
- ``wrench_twist``: the torque interface (eq. 3): every physics step the hybrid keypoint impedance
  (``policies.controller.KeypointImpedance``) turns the twist and wrench into joint torques, which the
  arm applies as they are.
Both read the encoders as the 1 kHz loop of a real arm does (``Sensors``), never the simulator's state.
The kind is the task's, unless the agent declares its own (``AgentBase.actuation``).
"""

from __future__ import annotations

import numpy as np

from kpam2_data.nominal import NominalFrame
from kpam2_data.state import AgentOutput
from kpam2_data.tasks import TaskSpec
from policies.controller import JointSpaceController, KeypointImpedance
from sim_dart.driver import JointTorqueDriver, JointVelocityDriver
from sim_dart.sensors import Sensors


class VelocityActuation:
    def __init__(self, scene, controller: JointSpaceController, sensors: Sensors, relinearize_every: int):
        self.driver = JointVelocityDriver(scene)
        self.controller, self.sensors, self.every = controller, sensors, relinearize_every
        self.twist_world = np.zeros(6)

    @property
    def tau_cmd(self) -> np.ndarray:
        return self.driver.tau_cmd

    def hold(self) -> None:
        """One physics step's command before t = 0: the servo holds its reference."""
        self.driver.apply()

    def command(self, out: AgentOutput, nominal: NominalFrame, spec: TaskSpec) -> None:
        self.twist_world = nominal.vector6_to_world(out.twist)

    def step(self, step: int) -> None:
        if step % self.every == 0:
            c = self.controller
            q = self.sensors.joint_positions()
            c.update(q)
            self.driver.command(c.twist_to_joint_velocity(c.keypoint_jacobian(), self.twist_world, q))
        self.driver.apply()


class TorqueActuation:
    def __init__(self, scene, controller: JointSpaceController, sensors: Sensors, q_start: np.ndarray):
        self.driver = JointTorqueDriver(scene)
        self.sensors = sensors
        self.impedance = KeypointImpedance(controller, scene.world.getTimeStep())
        self.impedance.reset(q_start)  # hold where the pick-and-place put the keypoint

    @property
    def tau_cmd(self) -> np.ndarray:
        return self.driver.tau_cmd

    def _control(self) -> None:
        self.driver.command(self.impedance.torque(self.sensors.joint_positions(), self.sensors.joint_velocities()))
        self.driver.apply()

    def hold(self) -> None:
        self._control()

    def command(self, out: AgentOutput, nominal: NominalFrame, spec: TaskSpec) -> None:
        wrench = None if out.wrench is None else nominal.vector6_to_world(out.wrench)
        self.impedance.command(nominal.vector6_to_world(out.twist), wrench, spec.wrench_axes)

    def step(self, step: int) -> None:
        self._control()


def make_actuation(kind: str, scene, controller: JointSpaceController, sensors: Sensors, relinearize_every: int,
                   q_start: np.ndarray):
    """The actuation of action kind ``kind`` (``TaskSpec.action``, or the agent's own ``actuation``)."""
    if kind == "wrench_twist":
        return TorqueActuation(scene, controller, sensors, q_start)
    return VelocityActuation(scene, controller, sensors, relinearize_every)
