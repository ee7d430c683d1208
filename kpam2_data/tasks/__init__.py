"""Task specs, registered by name: what every package shares about a task.

A spec names the task's oriented keypoints (the tool keypoints the agent moves, tracked through the
robot's kinematics, then the perceived target keypoints), its failure reasons, its progress metric
(an outcome key), the action it commands, and the state and action layouts recorded in
``/agent/state`` and exported for imitation. The simulator (``sim_dart.tasks``), the agents
(``policies.agents``), the trial loop (``recorders``) and the reports (``reports.tasks``) look the spec up
by the ``task`` of a trial's metadata. Importing this package registers the built-in tasks.
"""

from __future__ import annotations

from dataclasses import dataclass

from kpam2_data.registry import register
from kpam2_data.state import ACTION_NAMES, WRENCH_ACTION_NAMES, WRENCH_NAMES, pose_names

#: failure reasons every task can end with; a task's own come first in its ``reasons``.
GENERIC_REASONS = ("timeout", "safety_stop", "joint_limit", "sim_fault")
#: action kinds: a keypoint twist (joint-velocity interface, eq. 2), or a keypoint wrench and twist
#: (torque interface, eq. 3, hybrid with an impedance on the twist axes).
ACTION_KINDS = ("twist", "wrench_twist")
#: the runner's phases once an agent of a ``releases`` task is done (``recorders.pick.ReleaseAndRetreat``)
RELEASE_PHASES = ("release", "retreat", "settle")
#: the exported action dimension that says the agent is done and the object is to be let go of
RELEASE_ACTION = "release"


class TaskError(ValueError):
    pass


@dataclass(frozen=True)
class TaskSpec:
    name: str
    tool_keypoints: tuple[str, ...]  # on the grasped tool, tracked through kinematics; the first is the agent's
    target_keypoints: tuple[str, ...]  # perceived once in the world; the first defines the nominal frame
    reasons: tuple[str, ...]  # every failure reason, in the order tables list them
    progress: str  # outcome key of the task's progress metric
    progress_label: str  # human label with unit, for tables and plots
    progress_scale: float  # multiply to show in the label's unit
    action: str  # one of ACTION_KINDS
    instruction: str  # LeRobot task text; ``{category}`` is filled in
    truth_names: tuple[str, ...] = ()  # ground truth the judge records per tick on /task/truth (none: not written)
    # Wrench-action tasks: the axes of the agent keypoint's own frame (0-2 force along x, y, z) on which
    # the controller applies the commanded wrench; the other axes track the twist by impedance.
    wrench_axes: tuple[int, ...] = ()
    # The nominal frame: the first target keypoint's pose ("target"), or its position and heading with z
    # up against gravity ("upright"), for tasks whose target may be tilted.
    nominal: str = "target"
    # The agent ends its part by saying it is done; the runner then lets go of the object, retreats and waits
    # (its phases: ``RELEASE_PHASES``). A learned agent's dataset gains a ``release`` action (1 from then on).
    releases: bool = False

    def __post_init__(self):
        if self.action not in ACTION_KINDS:
            raise TaskError(f"task '{self.name}': action must be one of {ACTION_KINDS}")
        if self.nominal not in ("target", "upright"):
            raise TaskError(f"task '{self.name}': nominal must be 'target' or 'upright'")
        missing = set(GENERIC_REASONS) - set(self.reasons)
        if missing:
            raise TaskError(f"task '{self.name}': reasons lack {sorted(missing)}")

    @property
    def keypoints(self) -> tuple[str, ...]:
        return self.tool_keypoints + self.target_keypoints

    @property
    def agent_keypoint(self) -> str:
        """The keypoint whose twist (and wrench) the agent commands and where the virtual sensor sits."""
        return self.tool_keypoints[0]

    @property
    def pose_names(self) -> tuple[str, ...]:
        return pose_names(self.keypoints)

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.pose_names + WRENCH_NAMES

    @property
    def action_names(self) -> tuple[str, ...]:
        return ACTION_NAMES + (WRENCH_ACTION_NAMES if self.action == "wrench_twist" else ())

    @property
    def learned_action_names(self) -> tuple[str, ...]:
        """The action of an exported dataset: the agent's, then for ``releases`` tasks the ``release``
        signal (0 while the agent acts, 1 once it has said it is done: a gripper-open command)."""
        return self.action_names + ((RELEASE_ACTION,) if self.releases else ())

    @property
    def extra_topics(self) -> tuple[str, ...]:
        """The ``kpam2_data.mcap_format.TASK_TOPICS`` this task's files hold."""
        return (("/action/keypoint_wrench",) if self.action == "wrench_twist" else ()) + \
            (("/task/truth",) if self.truth_names else ())


_SPECS: dict[str, TaskSpec] = {}


def register_task_spec(spec: TaskSpec) -> TaskSpec:
    register(_SPECS, spec.name, spec, "task spec")
    return spec


def task_names() -> list[str]:
    return sorted(_SPECS)


def task_spec(name: str) -> TaskSpec:
    try:
        return _SPECS[name]
    except KeyError:
        raise TaskError(f"unknown task '{name}' (known: {', '.join(task_names())})") from None


#: the task of a trial file whose metadata names none (recorded before the task layer).
LEGACY_TASK = "peg_hole"


def task_of(trial_meta: dict) -> str:
    """The task a trial's metadata names: ``LEGACY_TASK`` for a file from before the task layer."""
    return trial_meta.get("task") or LEGACY_TASK


def all_reasons() -> tuple[str, ...]:
    """Every task's reasons, each once: peg-hole's order first (the registry's order after)."""
    seen: dict[str, None] = {}
    for spec in _SPECS.values():
        seen.update(dict.fromkeys(spec.reasons))
    return tuple(seen)


from kpam2_data.registry import import_submodules  # noqa: E402

import_submodules(__name__, __path__)  # every task module here registers itself: adding a task edits no list
