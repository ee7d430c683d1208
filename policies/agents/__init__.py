"""Agents: keypoint state in, keypoint twist out. Importing this package registers the built-ins."""

from policies.agents import kpam2_peg_hole, kpam2_place, kpam2_wiping, lerobot_agent, open_loop, pose_icp, pose_icp_place  # noqa: F401
from policies.agents.base import Agent, AgentError, agent_names, agent_tasks, make_agent, register_agent  # noqa: F401
