"""recorders: the trial loop wiring simulator, perception, agent and controller; one MCAP per trial."""
