"""policies: agents, the joint-space controller and (later) imitation training. Imports kpam2_data,
never sim_dart: everything here must run against a real robot."""
