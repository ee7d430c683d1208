"""The one agent interface: keypoint observation in the nominal frame -> keypoint twist (and wrench).

Hand-written feedback agents, baselines and learned agents all implement it, so the trial loop,
the recorder and the reports never care which one runs. Agents are registered by name with the tasks
they serve (``kpam2_data.tasks``) and built by ``make_agent(name, overrides, task)``: ``kpam2`` and
``open_loop`` have one implementation per task; ``lerobot:PATH`` serves any task its checkpoint was
trained on.

An agent's abilities beyond the interface are declared, not probed: ``AgentBase`` holds every one with its
default (nothing needed, nothing fitted), and the trial loop reads them as attributes. Agents with prior
knowledge or perception of their own (the 6-DoF-pose baselines ``pose_icp``) override ``for_category``,
``needs_cloud`` / ``needs_table_cloud`` with ``perceive_table``, and ``fitted_frames``; an agent without
force control on a force task (open-loop wiping) sets ``actuation``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Callable, Protocol

from kpam2_data.registry import register
from kpam2_data.state import AgentOutput, KeypointObservation


class Agent(Protocol):
    """What the trial loop calls every trial and tick. The optional abilities, with their defaults, are
    ``AgentBase``'s, which every agent subclasses."""

    name: str
    rate_hz: float

    def reset(self, obs: KeypointObservation) -> None: ...

    def act(self, obs: KeypointObservation) -> AgentOutput: ...

    def config_dict(self) -> dict: ...


class AgentError(ValueError):
    pass


class AgentBase:
    """What every agent has, and the optional abilities with their defaults. A subclass built from a config
    dataclass with a ``rate_hz`` field needs no ``__init__`` of its own beyond its state."""

    name: str = ""
    #: the first observation carries the depth camera's cloud (nominal frame)
    needs_cloud: bool = False
    #: before the pick, ``perceive_table`` is given the camera's capture of the table and the detections
    needs_table_cloud: bool = False
    #: the interface its actions go to: None, the task's (``TaskSpec.action``); ``"twist"``, the joint servo
    #: of eq. (2) even where the task's own is the torque interface (an agent with no force control)
    actuation: str | None = None

    def __init__(self, config):
        self.config = config
        self.rate_hz = config.rate_hz
        self.fit_error = ""  # why its own perception failed, for the trial's failure detail

    def config_dict(self) -> dict:
        """The trial metadata's ``agent_config``."""
        return asdict(self.config)

    def check_task(self, task: str) -> None:
        """Refuse a task the agent was not made for (``AgentError``); an agent serving any task may still
        have been made for one (a checkpoint's layout)."""

    def for_category(self, category: str) -> None:
        """Pick the object category's prior knowledge (a template), before any trial."""

    def perceive_table(self, cloud, detections: dict) -> dict:
        """With ``needs_table_cloud``: the keypoints' estimates that stand in for ``detections`` (empty:
        the fit failed, ``fit_error`` says why)."""
        raise NotImplementedError(f"{type(self).__name__} declares needs_table_cloud without perceive_table")

    def fitted_frames(self) -> dict | None:
        """The keypoints it estimated itself (nominal frame), recorded after ``reset``; None: none."""
        return None


ANY_TASK = "*"
_REGISTRY: dict[str, dict[str, tuple[type, Callable]]] = {}  # name -> task -> (config class, factory)


def register_agent(name: str, config_cls: type, tasks: tuple[str, ...] = (ANY_TASK,)):
    def wrap(factory):
        for task in tasks:
            register(_REGISTRY.setdefault(name, {}), task, (config_cls, factory), f"agent '{name}' for task")
        return factory

    return wrap


def agent_names(task: str | None = None) -> list[str]:
    """Registered agents; with ``task``, those that serve it."""
    from policies import agents  # noqa: F401  (registers the built-in agents)

    return sorted(n for n, by_task in _REGISTRY.items() if task is None or task in by_task or ANY_TASK in by_task)


def agent_tasks(name: str) -> list[str]:
    """The tasks an agent serves (``*``: any)."""
    return sorted(_REGISTRY.get(name, {}))


def make_agent(spec: str, overrides: dict | None = None, task: str = "peg_hole", category: str = "") -> AgentBase:
    """Build the agent registered as ``spec``'s name for ``task``; ``overrides`` set fields of its config
    dataclass. An agent with prior knowledge per object category (a template) is told the ``category``."""
    from policies import agents  # noqa: F401  (registers the built-in agents)

    name = spec.split(":", 1)[0]
    if name not in _REGISTRY:
        raise AgentError(f"unknown agent '{spec}' (known: {', '.join(agent_names())})")
    by_task = _REGISTRY[name]
    if task not in by_task and ANY_TASK not in by_task:
        raise AgentError(f"agent '{name}' does not serve task '{task}' (agents for it: {', '.join(agent_names(task))})")
    config_cls, factory = by_task.get(task) or by_task[ANY_TASK]
    overrides = dict(overrides or {})
    known = {f.name for f in fields(config_cls)}
    unknown = set(overrides) - known
    if unknown:
        raise AgentError(f"agent '{name}' has no option(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(known))})")
    agent = factory(config_cls(**overrides), spec)
    agent.check_task(task)
    if category:
        agent.for_category(category)
    return agent


@dataclass(frozen=True)
class EmptyConfig:
    pass
