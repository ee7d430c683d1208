"""Simulated tasks, registered by name (ManiSkill's ``@register_env``, split along kpam2's seams).

A simulated task owns everything about its world that the generic episode loop
(``recorders.episode``) must not know:

- ``config_cls``: a frozen dataclass of its sampling ranges and judge thresholds;
- its instance families, parsed from the objects YAML (``sim_dart.objects``, ``task:`` of a category);
- ``sample(rng, instances, split, T_world_hand_home, category)``: the setup of one trial, drawn from the trial's
  one generator: instance, grasp, target pose, and the one-shot perception of every keypoint;
- ``build(setup, q_arm)``: the DART scene (``sim_dart.scene``) with the tool in the hand;
- ``evaluate(scene, setup)``: per agent tick, the judge against the true geometry: the progress metric,
  an outcome when the trial is decided (success or a task failure), and the ground truth it used;
- ``end(setup, last, agent_done, time_limit)``: the outcome when the loop ends undecided;
- ``capture_cloud(scene, setup, rng)``: the depth camera's one capture at t = 0 (world frame), for agents
  that fit templates to a point cloud (tasks without a camera refuse);
- for tasks that pick their object up first (``recorders.pick``): ``build_pick(setup, q_arm)``, the world
  with the object free on the table and the gripper servoed (``sim_dart.gripper``), and
  ``judge_grasp(scene, T_hand_object_closed)``, the grasp's outcome after the lift, and ``held_scene``, the
  world the trial goes on in; the setup gives the keypoint the grasp is planned from
  (``Setup.grasp_keypoint``, the object's ``grasp_symmetry``) and takes the grasp (``Setup.grasped``);
- for tasks that let the object go (``releases``): ``release(scene, setup)``, called when the agent is done.

The task's spec (keypoints, reasons, progress metric, action kind) is ``kpam2_data.tasks``. A simulated
task never imports ``policies``: the hand's pose at home comes from the caller.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.registry import register
from kpam2_data.tasks import TaskError, TaskSpec, task_spec
from sim_dart.gripper import pad_centre_height
from sim_dart.perception import PerceptionConfig, centred_in_fingers


@dataclass
class Setup:
    """What every task's setup gives the episode loop. Tasks subclass it with their own draws."""

    instance: object  # sim_dart.objects.Instance
    T_hand_tool: np.ndarray  # true grasp: the tool body (its frame is the agent keypoint) in the hand
    tool_perceived: dict[str, np.ndarray]  # tool keypoint -> T_hand_keypoint as the agent believes it
    targets_perceived: dict[str, OrientedKeypoint]  # target keypoint -> its one detection, world frame
    payload_mass: float  # kg, the tool's mass as the controller is told (a configured payload)
    T_hand_payload_com: np.ndarray  # the payload's centre of mass in the hand, as the controller is told
    T_world_start: np.ndarray  # where the pick-and-place puts the agent keypoint (as perceived) at t = 0
    q_start: np.ndarray | None = None  # the arm configuration the pick-and-place found (set by the caller)
    look: dict | None = None  # two-step perception's second look, as ``recorders.look`` measured it

    def metadata(self) -> dict:
        return {}

    @property
    def picks(self) -> bool:
        """Whether the object starts on the table and is picked before t = 0."""
        return False

    def grasp_keypoint(self) -> OrientedKeypoint:
        raise TaskError("this task's object starts in the hand: there is no grasp to plan")

    def carry_poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The perceived agent keypoint on the table, ``T_world_start`` (world; kPAM's T_action is the motion
        between them) and where the agent is to take it from there (the perceived target), for a grasp planner
        that checks the arm can carry its grasp all the way; None: not used."""
        return None

    @property
    def grasp_held(self) -> float | None:
        """m of the object between the pads, below its perceived top keypoint (None: the grasp plan's own)."""
        return None

    @property
    def grasp_symmetry(self) -> int:
        """Turns about the object's axis that give the same grasp (``policies.planning.aligned_rotation``)."""
        return 4

    def grasped(self, T_hand_tool: np.ndarray, T_world_hand_grasp: np.ndarray, finger_positions: np.ndarray) -> None:
        raise TaskError("this task's object starts in the hand")

    def static_frames(self) -> list[tuple[str, str, np.ndarray]]:
        return []


@dataclass
class Evaluation:
    progress: float  # the spec's progress metric, from the true geometry
    outcome: tuple[str, str] | None = None  # (reason or "success", detail) once the trial is decided
    truth: dict = field(default_factory=dict)  # ground-truth values of this tick (recorded by tasks that log them)


class SimTask:
    """One simulated task (the module docstring lists what each method owns). A subclass sets
    ``config_cls``, implements ``sample``, ``build``, ``evaluate`` and ``end``, and, where its trials use them,
    the camera (``capture_cloud``), the pick (``build_pick``, ``judge_grasp``) and the release."""

    name: str = ""
    config_cls: type = object

    def __init__(self, config=None, perception: PerceptionConfig = PerceptionConfig()):
        self.config = config if config is not None else self.config_cls()
        self.perception = perception  # the keypoint detections before the grasp
        if perception.two_step and self.looks_at is None:
            raise TaskError(f"task '{self.name}' has no second look: two-step perception is for "
                            f"{', '.join(n for n, cls in sorted(_REGISTRY.items()) if cls.looks_at) or 'no task'}")
        self.spec: TaskSpec = task_spec(self.name)

    @property
    def releases(self) -> bool:
        """The object is let go of when the agent is done (``release``), then the judge waits (the spec's)."""
        return self.spec.releases

    # Two-step perception (``PerceptionConfig.two_step``): the target keypoint the wrist camera looks at a
    # second time from close up (``recorders.look``); None: the task has no second look.
    looks_at: str | None = None

    def true_target(self, setup: Setup, name: str) -> OrientedKeypoint:
        """The true pose of target keypoint ``name`` (world), for the second look's detection."""
        raise TaskError(f"task '{self.name}' has no second look")

    def seen_again(self, setup: Setup, detection: OrientedKeypoint) -> None:
        """The second look's detection of ``looks_at`` replaces the first; the start pose follows it."""
        raise TaskError(f"task '{self.name}' has no second look")

    def sample(self, rng: np.random.Generator, instances: list, split: str | None,
               T_world_hand_home: np.ndarray, category: str = "") -> Setup:
        """One trial's setup, every draw from ``rng`` (the trial's one generator): an instance of ``split``
        (None: any), the grasp, the target's pose, the one-shot perception of every keypoint."""
        raise NotImplementedError

    def build(self, setup: Setup, q_arm: np.ndarray):
        """The trial's DART scene (``sim_dart.scene.Scene``): the arm at ``q_arm``, the tool in the hand,
        the target where ``setup`` put it."""
        raise NotImplementedError

    def evaluate(self, scene, setup: Setup) -> Evaluation:
        """The judge, once per agent tick, on the true geometry (never the perceived): the progress metric,
        the outcome once the trial is decided, the ground truth it used."""
        raise NotImplementedError

    def end(self, setup: Setup, last: Evaluation | None, agent_done: bool, time_limit: float) -> tuple[str, str]:
        """``(reason, detail)`` of a trial the loop ends undecided: time ran out, or the agent said it was
        done (``agent_done``); ``last`` is the last tick's evaluation (None: no tick ran)."""
        raise NotImplementedError

    def capture_cloud(self, scene, setup: Setup, rng: np.random.Generator) -> np.ndarray:
        """The depth camera's one capture (N x 3, world frame), noise from ``rng``."""
        raise TaskError(f"task '{self.name}' has no depth camera (agents that need a point cloud cannot run it)")

    def build_pick(self, setup: Setup, q_arm: np.ndarray):
        """The pick's world: the object free on the table, the fingers open and servoed."""
        raise TaskError(f"task '{self.name}' does not pick its object up")

    def grasp_weld_force(self) -> float | None:
        """N each finger must press the object with, once the fingers stalled on it, for the pick to weld it in
        the hand (``Gripper.weld_if_pressed``); None: it is held by friction alone."""
        return None

    def judge_grasp(self, scene, T_hand_object_closed: np.ndarray) -> tuple[str, str] | None:
        """After the lift: ``(reason, detail)`` of a grasp that failed, None for one that held."""
        raise TaskError(f"task '{self.name}' does not pick its object up")

    def grasped(self, setup: Setup, T_hand_object: np.ndarray, T_world_hand_grasp: np.ndarray,
                finger_positions: np.ndarray) -> None:
        """The pick held: the setup takes the grasp (``Setup.grasped``: the table's perceived keypoints carried
        into the hand), then, if the perception centres in the fingers, the perceived tool keypoints and the
        payload's centre move onto the fingers' midpoint (the agent keypoint's z is the object's axis)."""
        setup.grasped(T_hand_object, T_world_hand_grasp, finger_positions)
        if self.perception.centre_in_fingers:
            axis = setup.tool_perceived[self.spec.agent_keypoint]
            moved = centred_in_fingers({**setup.tool_perceived, "": setup.T_hand_payload_com}, axis, finger_positions,
                                       pad_centre_height())
            setup.T_hand_payload_com = moved.pop("")
            setup.tool_perceived = moved

    def held_scene(self, pick_scene, setup: Setup):
        """The trial's world after a pick that held: by default built anew (``build``) at the arm's
        configuration, the object welded where it is (DART's Python binding cannot re-parent a free body)."""
        return self.build(setup, pick_scene.arm_positions())

    def release(self, scene, setup: Setup) -> None:
        """Let go of the object (``releases`` tasks), once the agent is done; the judge then waits."""
        raise TaskError(f"task '{self.name}' does not release its object")


_REGISTRY: dict[str, type] = {}


def register_sim_task(name: str):
    def wrap(cls):
        register(_REGISTRY, name, cls, "simulated task")
        cls.name = name
        return cls

    return wrap


def sim_task_names() -> list[str]:
    return sorted(_REGISTRY)


def sim_task_class(name: str) -> type:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise TaskError(f"unknown task '{name}' (known: {', '.join(sim_task_names())})") from None


def make_sim_task(name: str, config=None, perception: PerceptionConfig = PerceptionConfig()) -> SimTask:
    return sim_task_class(name)(config, perception)


def pick(pool: list, split: str | None, rng: np.random.Generator, category: str):
    """One instance of the split (or of any split), drawn from the trial's generator."""
    pool = [i for i in pool if split is None or i.split == split]
    if not pool:
        raise ValueError(f"category '{category}' has no '{split}' instances")
    return pool[int(rng.integers(len(pool)))]


def start_above(T_world_target: np.ndarray, height: float) -> np.ndarray:
    """The kinematic place's start pose: the tool keypoint ``height`` straight above the (perceived) target
    keypoint, aligned with it."""
    return T_world_target @ se3.make_T(None, [0.0, 0.0, height])


from kpam2_data.registry import import_submodules  # noqa: E402

import_submodules(__name__, __path__)  # every task module here registers itself: adding a task edits no list
