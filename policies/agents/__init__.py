"""Agents: keypoint state in, keypoint twist out. Importing this package registers the built-ins."""

from kpam2_data.registry import import_submodules
from policies.agents.base import Agent, AgentError, agent_names, agent_tasks, make_agent, register_agent  # noqa: F401

import_submodules(__name__, __path__)  # every agent module here registers itself: adding one edits no list
