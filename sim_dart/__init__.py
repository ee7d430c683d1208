"""sim_dart: the DART world, the Panda, object categories, sensors and simulated perception."""
