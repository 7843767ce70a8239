"""Profiles: YAML files that describe a system, its controllers' gains and the trajectories."""
