"""How a trial's tool gets to its start pose before t = 0: one strategy per kind of start, chosen by the
task's setup (``start_for``), each owning its motion, its log and its reachability check. The episode loop
(``recorders.episode``) names no start and no task.

- ``InHand``: the tool is in the hand from the start (peg-hole, wiping): kPAM's kinematic pick-and-place
  (paper Sec. IV) brings the perceived agent keypoint to the task's start pose, then the task's world is built
  around the arm there. With two-step perception the world is built around the arm at home instead, and the
  arm moves for the second look (``recorders.look``), then to the start pose, sampled into a ``PickLog``.
- ``FromTable``: the object lies on the table (pick-then-insert, place): an agent that fits poses first
  gets the depth camera's cloud; the fingers pick the object (``recorders.pick``), and the arm carries it
  to the start pose (after the second look, with two-step perception); the pick and the carry are sampled into
  a ``PickLog``.

A start that fails (no fit, the pick or the carry blocked) returns a ``StartFailure``: the trial then ends
before t = 0 with its file holding the setup and the outcome.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data.robot import Q_HOME
from policies.controller import JointSpaceController
from policies.planning import lies, lying_grasps, plan_grasp
from recorders.look import look_pose, second_look
from recorders.pick import PickConfig, PickLog, carry, object_plan, run_pick


@dataclass
class Started:
    """The arm at the start pose (``setup.q_start``) in the task's world."""

    controller: JointSpaceController
    scene: object
    table_cloud: np.ndarray | None = None  # world: the camera's capture before the pick
    pick_log: PickLog | None = None


@dataclass
class StartFailure:
    """A start that did not reach t = 0: ``(reason, detail)``, the phase it failed in, and what it kept."""

    reason: str
    detail: str
    phase: str = "pick"
    scene: object = None  # the world the failure happened in, where there is one (the carry's)
    table_cloud: np.ndarray | None = None
    pick_log: PickLog | None = None


def pick_and_place(controller: JointSpaceController, T_world_target: np.ndarray):
    """kPAM pick-and-place (paper Sec. IV): T_action brings the perceived agent keypoint to its target
    pose (the task's ``T_world_start``). Returns the arm configuration."""
    q, ok = controller.ik(np.array(Q_HOME), T_world_target)
    if not ok:
        raise ValueError("pick-and-place: no IK solution for the start pose")
    return q


def _controller(task, setup) -> JointSpaceController:
    """The controller knows the perceived keypoint in the hand and the tool's mass (a configured payload)."""
    return JointSpaceController(setup.tool_perceived[task.spec.agent_keypoint], payload_mass=setup.payload_mass,
                                T_hand_payload_com=setup.T_hand_payload_com)


def reach(controller: JointSpaceController, T_world_target: np.ndarray, task: str, what: str) -> None:
    """The pick-and-place's IK reaches ``T_world_target``, else a one-line ``ValueError``."""
    try:
        pick_and_place(controller, T_world_target)
    except ValueError:
        p = T_world_target[:3, 3]
        raise ValueError(f"task '{task}': the {what} pose at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m cannot be "
                         "reached by the arm (check the task options' placement ranges)") from None


def reach_start(task, setup, name: str) -> None:
    reach(JointSpaceController(setup.tool_perceived[task.spec.agent_keypoint]), setup.T_world_start, name, "start")


def reach_look(task, setup, name: str, home: np.ndarray) -> None:
    """Two-step perception's look pose, the hand turned as at home, is reached too (nothing to check without it)."""
    if task.perception.two_step:
        T_hand_kp = setup.tool_perceived[task.spec.agent_keypoint]
        target = setup.targets_perceived[task.looks_at].position
        reach(JointSpaceController(T_hand_kp), look_pose(home @ T_hand_kp, T_hand_kp, target,
                                                        task.perception.look_distance), name, "second look's")


class InHand:
    """The tool welded in the hand from the start."""

    def check_reachable(self, task, setup, name: str, home: np.ndarray) -> None:
        reach_start(task, setup, name)
        reach_look(task, setup, name, home)

    def run(self, task, setup, agent, config, rng) -> Started | StartFailure:
        controller = _controller(task, setup)
        if not task.perception.two_step:
            setup.q_start = pick_and_place(controller, setup.T_world_start)
            return Started(controller, task.build(setup, setup.q_start))
        scene = task.build(setup, np.array(Q_HOME))
        log = PickLog(scene.world.getTimeStep())
        failure = (second_look(task, setup, scene, controller, config.relinearize_every, rng, log)
                   or carry(scene, controller, setup.T_world_start, config.relinearize_every, log=log))
        setup.q_start = scene.arm_positions()
        if failure is not None:
            log.sample(scene)
            return StartFailure(*failure, phase="look", scene=scene, pick_log=log)
        return Started(controller, scene, pick_log=log)


class FromTable:
    """The object picked from the table by the fingers, then carried to the start pose."""

    def check_reachable(self, task, setup, name: str, home: np.ndarray) -> None:
        plan, T_top = object_plan(PickConfig().plan, setup), setup.grasp_keypoint().T
        if lies(T_top, plan):  # the trial's planner chooses among these by its rollout: one of them must reach
            self._reach_any(task, setup, name, lying_grasps(T_top, plan))
            return
        T_grasp = plan_grasp(T_top, home[:3, :3], plan)  # the grasp as planned, and the object held there
        reach(JointSpaceController(np.eye(4)), T_grasp, name, "grasp")
        setup.grasped(np.eye(4), T_grasp, np.zeros(2))
        reach_start(task, setup, name)
        reach_look(task, setup, name, home)

    @staticmethod
    def _reach_any(task, setup, name: str, grasps: list[np.ndarray]) -> None:
        """Some grasp of ``grasps`` the arm reaches and, the object held there, its start pose too."""
        first = None
        for T_grasp in grasps:
            try:
                reach(JointSpaceController(np.eye(4)), T_grasp, name, "grasp")
                setup.grasped(np.eye(4), T_grasp, np.zeros(2))
                reach_start(task, setup, name)
                return
            except ValueError as err:
                first = first or err
        raise first

    def run(self, task, setup, agent, config, rng) -> Started | StartFailure:
        pick_scene, cloud = task.build_pick(setup, np.array(Q_HOME)), None
        if agent.needs_table_cloud:  # its own poses stand in for the detections
            cloud = task.capture_cloud(pick_scene, setup, rng)
            estimates = agent.perceive_table(cloud, setup.detections())
            if not estimates:
                return StartFailure("kinematic_failure", f"the pose fit failed: {agent.fit_error}", phase="fit",
                                    table_cloud=cloud)
            setup.use_estimates(estimates)
        log = PickLog(pick_scene.world.getTimeStep())
        picked = run_pick(task, setup, config.relinearize_every, scene=pick_scene, log=log)
        if picked.outcome is not None:
            log.sample(picked.scene)
            return StartFailure(*picked.outcome, table_cloud=cloud, pick_log=log)
        task.grasped(setup, picked.T_hand_object, picked.T_world_hand_grasp, picked.finger_positions)
        controller = _controller(task, setup)
        scene = task.held_scene(picked.scene, setup)
        failure = ((second_look(task, setup, scene, controller, config.relinearize_every, rng, log)
                    if task.perception.two_step else None)
                   or carry(scene, controller, setup.T_world_start, config.relinearize_every, log=log))
        setup.q_start = scene.arm_positions()
        if failure is not None:
            log.sample(scene)
            return StartFailure(*failure, scene=scene, table_cloud=cloud, pick_log=log)
        return Started(controller, scene, table_cloud=cloud, pick_log=log)


def start_for(setup) -> InHand | FromTable:
    """The start a task's setup asks for: picked from the table when its object lies there."""
    return FromTable() if setup.picks else InHand()
