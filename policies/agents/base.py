"""The one agent interface: keypoint observation in the nominal frame -> keypoint twist (and wrench).

Hand-written feedback agents, baselines and learned agents all implement it, so the trial loop,
the recorder and the reports never care which one runs. Agents are registered by name with the tasks
they serve (``kpam2_data.tasks``) and built by ``make_agent(name, overrides, task)``: ``kpam2`` and
``open_loop`` have one implementation per task; ``lerobot:PATH`` serves any task its checkpoint was
trained on.

Optional, for agents with prior knowledge or perception of their own (the 6-DoF-pose baseline ``pose_icp``):
``for_category(category)`` (called by ``make_agent``: pick the category's template), ``needs_cloud = True``
(the first observation carries the depth camera's cloud) and ``fitted_frames()`` (the keypoints it estimated
itself, recorded after ``reset``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable, Protocol

from kpam2_data.registry import register
from kpam2_data.state import AgentOutput, KeypointObservation


class Agent(Protocol):
    name: str
    rate_hz: float

    def reset(self, obs: KeypointObservation) -> None: ...

    def act(self, obs: KeypointObservation) -> AgentOutput: ...

    def config_dict(self) -> dict: ...


class AgentError(ValueError):
    pass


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


def make_agent(spec: str, overrides: dict | None = None, task: str = "peg_hole", category: str = "") -> Agent:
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
    check = getattr(agent, "check_task", None)
    if check is not None:  # an agent serving any task may still have been made for one (a checkpoint)
        check(task)
    bind = getattr(agent, "for_category", None)
    if bind is not None and category:
        bind(category)
    return agent


@dataclass(frozen=True)
class EmptyConfig:
    pass
