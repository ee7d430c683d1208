"""The one agent interface: keypoint observation in the nominal frame -> keypoint twist.

Hand-written feedback agents, baselines and learned agents all implement it, so the trial loop,
the recorder and the reports never care which one runs. Agents are registered by name and built by
``make_agent``: ``kpam2``, ``open_loop`` (and later ``lerobot:PATH``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable, Protocol

from kpam2_data.state import AgentOutput, KeypointObservation


class Agent(Protocol):
    name: str
    rate_hz: float

    def reset(self, obs: KeypointObservation) -> None: ...

    def act(self, obs: KeypointObservation) -> AgentOutput: ...

    def config_dict(self) -> dict: ...


class AgentError(ValueError):
    pass


_REGISTRY: dict[str, tuple[type, Callable]] = {}


def register_agent(name: str, config_cls: type):
    def wrap(factory):
        _REGISTRY[name] = (config_cls, factory)
        return factory

    return wrap


def agent_names() -> list[str]:
    return sorted(_REGISTRY)


def make_agent(spec: str, overrides: dict | None = None) -> Agent:
    """Build an agent from its registered name; ``overrides`` set fields of its config dataclass."""
    from policies import agents  # noqa: F401  (registers the built-in agents)

    name = spec.split(":", 1)[0]
    if name not in _REGISTRY:
        raise AgentError(f"unknown agent '{spec}' (known: {', '.join(agent_names())})")
    config_cls, factory = _REGISTRY[name]
    overrides = dict(overrides or {})
    known = {f.name for f in fields(config_cls)}
    unknown = set(overrides) - known
    if unknown:
        raise AgentError(f"agent '{name}' has no option(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(known))})")
    return factory(config_cls(**overrides), spec)


@dataclass(frozen=True)
class EmptyConfig:
    pass
