"""Simulation assets: the HyQ model (sims/hyq) and the course scenes (sims/scenes)."""
