"""Pick-then-insert before t = 0: the arm picks the object up from the table, then carries it to the start.

- **Pick** (in the task's pick world, ``SimTask.build_pick``: the object a free body, the gripper's fingers
  servoed, ``sim_dart.gripper``): from home to straight above the grasp that ``policies.planning.plan_grasp``
  plans from the perceived top keypoint (from above, or at the top end of an object lying on its side), down
  to it, close until the fingers stall on the object (then, for a task that asks for it, weld it in the hand
  if both press it: ``SimTask.grasp_weld_force``), lift. The task judges the grasp on the true state
  (``judge_grasp``). The hand's pose when the fingers closed, from the controller's kinematics, carries the
  object's detection on the table into the hand: that is the perceived grasp, and the true one is where the
  object really is in the hand after the lift.
- **The weld.** DART's Python binding cannot re-parent a free body onto the hand at run time, so once the
  grasp holds the trial's world is built anew (``SimTask.build``) at the arm's configuration after the lift,
  the object welded in the hand at its true grasp and the fingers where they closed. Nothing moves between
  the two worlds: the arm is still, the object rests in the fingers.
- **Carry** (kPAM's place, paper Sec. IV, now a motion): ``T_action`` moves the perceived tool keypoint up to
  the transit height, over its start pose and down onto it, by the hand's pose servo through eq. (2).
- **Release** (tasks that let go of the object, ``SimTask.releases``): once the agent is done, the runner
  opens the fingers, holds still, retreats straight up and waits for the object to settle
  (``ReleaseAndRetreat``, in place of the agent), and the task judges where the object ended.

Both motions run on the arm's joint-velocity servo (``sim_dart.driver``) at the physics rate, the pose servo
re-solved every ``relinearize_every`` steps, as the trial loop does. A ``PickLog`` given to them keeps the
arm, the fingers, the hand and the true object every ``PickLogConfig.every`` steps, for the trial file
(``/pick/joint_states``, ``/pick/tf``, before t = 0): the grasp as it happened, for the replay.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from kpam2_data import se3
from kpam2_data.robot import FINGER_JOINTS, Q_HOME
from kpam2_data.state import AgentOutput, KeypointObservation
from kpam2_data.tasks import RELEASE_PHASES
from policies.controller import JointSpaceController
from policies.planning import GraspPlanConfig, carry_legs, pick_legs, plan_grasp, ramp, reached, servo_twist
from sim_dart.driver import JointVelocityDriver
from sim_dart.gripper import Gripper


@dataclass(frozen=True)
class PickConfig:
    plan: GraspPlanConfig = GraspPlanConfig()
    close_time: float = 3.0  # s at most for the fingers to close and stall
    stall_speed: float = 0.001  # m/s: both fingers slower than this for stall_time are stalled on the object
    stall_time: float = 1.0  # s: 0.1 and 0.3 s let wide bricks (24-32 mm across, wider than the pads) pivot out on the lift
    settle_time: float = 0.3  # s held still after the lift before the grasp is judged


@dataclass
class PickResult:
    outcome: tuple[str, str] | None  # (reason, detail) when the pick failed
    q_arm: np.ndarray  # the arm after the lift
    T_world_hand_grasp: np.ndarray  # the hand when the fingers closed, as the controller's kinematics put it
    T_hand_object: np.ndarray  # the true grasp after the lift
    finger_positions: np.ndarray  # m per finger, where they stalled
    duration: float  # s of sim time
    scene: object = None  # the pick's world, as the pick left it


@dataclass(frozen=True)
class PickLogConfig:
    every: int = 20  # physics steps between samples (20 ms at 1 ms: the replay's display rate and more)


@dataclass
class PickSample:
    step: int  # physics steps since the pick began
    q_arm: np.ndarray  # rad
    fingers: np.ndarray  # m per finger, FINGER_JOINTS order
    T_world_hand: np.ndarray
    T_world_object: np.ndarray  # the true object (the task's first tool keypoint)


class PickLog:
    """The state before t = 0, sampled every ``config.every`` physics steps of the pick and the carry (both
    worlds: the steps are counted here, not read off a world's clock)."""

    def __init__(self, dt: float, config: PickLogConfig = PickLogConfig()):
        self.dt, self.config = dt, config
        self.steps = 0
        self.samples: list[PickSample] = []

    def step(self, scene) -> None:
        """Called before each physics step: the state the step starts from."""
        if self.steps % self.config.every == 0:
            self.sample(scene)
        self.steps += 1

    def sample(self, scene) -> None:
        fingers = np.array([scene.robot.getJoint(name).getPosition(0) for name in FINGER_JOINTS])
        self.samples.append(PickSample(self.steps, scene.arm_positions().copy(), fingers, scene.hand_in_world().copy(),
                                       scene.tool_in_world().copy()))

    def times(self, t_end: float) -> np.ndarray:
        """s on the trial clock of each sample, the last logged step ending ``t_end`` before t = 0."""
        return np.array([(s.step - self.steps) * self.dt for s in self.samples]) - t_end


class HandMotion:
    """A frame on the hand (the controller's keypoint) servoed to waypoints on the joint-velocity servo."""

    def __init__(self, scene, controller: JointSpaceController, every: int, log: PickLog | None = None):
        self.scene, self.controller, self.every, self.log = scene, controller, every, log
        self.driver = JointVelocityDriver(scene)
        self.twist = np.zeros(6)  # the last commanded twist (the servo ramps from it)

    def step(self) -> None:
        if self.log is not None:
            self.log.step(self.scene)
        self.driver.apply()
        self.scene.step()  # the gripper, where the scene has one, is applied there

    def frame(self) -> np.ndarray:
        self.controller.update(self.scene.arm_positions())
        return self.controller.keypoint_in_world()

    def move_to(self, T_target: np.ndarray, speed: float, config: PickConfig) -> bool:
        """Servo the frame onto ``T_target`` at ``speed``; False if it is not there within ``segment_time``."""
        plan, dt = config.plan, self.scene.world.getTimeStep()
        for step in range(int(round(plan.segment_time / dt))):
            if step % self.every == 0:
                T = self.frame()
                if reached(T, T_target, plan):
                    self._command(np.zeros(6))
                    return True
                self.twist = ramp(servo_twist(T, T_target, speed, plan), self.twist, self.every * dt, plan)
                self._command(self.twist)
            self.step()
        self._command(np.zeros(6))
        return False

    def _command(self, twist: np.ndarray) -> None:
        self.twist = twist
        c = self.controller
        self.driver.command(c.twist_to_joint_velocity(c.keypoint_jacobian(), twist, self.scene.arm_positions()))

    def hold(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.scene.world.getTimeStep()))):
            self.step()


def object_plan(plan: GraspPlanConfig, setup) -> GraspPlanConfig:
    """The grasp plan for the setup's object: its symmetry, and how much of it the pads hold where it says."""
    held = setup.grasp_held
    return replace(plan, symmetry=setup.grasp_symmetry, **({"held": held} if held is not None else {}))


def run_pick(task, setup, every: int, config: PickConfig = PickConfig(), scene=None,
             log: PickLog | None = None) -> PickResult:
    """The pick from home; ``setup`` holds the object's detections on the table; ``scene``: the task's pick
    world (``build_pick``) if built already; ``log``: where the state is sampled (none: not kept)."""
    scene = scene if scene is not None else task.build_pick(setup, np.array(Q_HOME))
    gripper = scene.gripper = Gripper(scene.robot)
    motion = HandMotion(scene, JointSpaceController(np.eye(4)), every, log)
    plan = object_plan(config.plan, setup)
    T_grasp = plan_grasp(setup.grasp_keypoint().T, motion.frame()[:3, :3], plan, setup.carry_poses(), scene.arm_positions())

    def result(outcome, T_world_hand_grasp=np.eye(4), T_hand_object=np.eye(4)):
        return PickResult(outcome, scene.arm_positions(), T_world_hand_grasp, T_hand_object, gripper.positions(),
                          scene.time, scene)

    (T_above, free_speed), (_, approach_speed), (T_lift, lift_speed) = pick_legs(T_grasp, plan)
    for T, speed, where in ((T_above, free_speed, "above the grasp"), (T_grasp, approach_speed, "to the grasp")):
        if not motion.move_to(T, speed, config):
            # the planned motion ran into something (the object where the plan did not expect it) or out of reach
            return result(("kinematic_failure", f"the hand could not move {where} (blocked or out of reach)"))
    gripper.close()
    dt = scene.world.getTimeStep()
    still = 0
    for _ in range(int(round(config.close_time / dt))):
        motion.step()
        still = 0 if max(abs(j.getVelocity(0)) for j in gripper.joints) >= config.stall_speed else still + 1
        if still * dt >= config.stall_time:
            break
    weld_force = task.grasp_weld_force()
    if weld_force is not None:
        gripper.weld_if_pressed(scene.world, scene.hand, scene.tool, weld_force)
    T_world_hand_grasp = motion.frame()
    T_hand_object_closed = se3.T_inv(scene.hand_in_world()) @ scene.tool_in_world()
    if not motion.move_to(T_lift, lift_speed, config):
        return result(("grasp_failed", "the hand could not lift the object"), T_world_hand_grasp)
    motion.hold(config.settle_time)
    outcome = task.judge_grasp(scene, T_hand_object_closed)
    return result(outcome, T_world_hand_grasp, se3.T_inv(scene.hand_in_world()) @ scene.tool_in_world())


def carry(scene, controller: JointSpaceController, T_world_start: np.ndarray, every: int,
          config: PickConfig = PickConfig(), log: PickLog | None = None) -> tuple[str, str] | None:
    """Move the controller's (perceived) tool keypoint up to the transit height, over ``T_world_start`` and
    down onto it; (reason, detail) if a leg is blocked."""
    motion = HandMotion(scene, controller, every, log)
    for T, speed in carry_legs(motion.frame(), T_world_start, config.plan):
        if not motion.move_to(T, speed, config):
            p = motion.frame()[:3, 3]
            return "kinematic_failure", f"the carry to the start pose stopped at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"
    return None


RELEASE, RETREAT, SETTLE = RELEASE_PHASES


@dataclass(frozen=True)
class ReleaseConfig:
    open_time: float = 0.5  # s still while the fingers open
    retreat_speed: float = 0.05  # m/s straight up (nominal z)
    retreat_time: float = 1.2  # s
    settle_time: float = 1.0  # s still before the judge


class ReleaseAndRetreat:
    """The runner's end of a trial that lets go of its object (the fingers were opened at ``t_release``):
    still, then up, then still, as twists of the agent keypoint, recorded like the agent's."""

    def __init__(self, t_release: float, config: ReleaseConfig = ReleaseConfig()):
        self.t0, self.config = t_release, config

    def act(self, obs: KeypointObservation) -> AgentOutput:
        c, s = self.config, obs.t - self.t0
        if s < c.open_time:
            return AgentOutput(np.zeros(6), RELEASE)
        if s < c.open_time + c.retreat_time:
            return AgentOutput(np.array([0.0, 0.0, c.retreat_speed, 0.0, 0.0, 0.0]), RETREAT)
        return AgentOutput(np.zeros(6), SETTLE, done=s >= c.open_time + c.retreat_time + c.settle_time)
