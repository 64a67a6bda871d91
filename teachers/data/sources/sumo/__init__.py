"""Simulated traffic from Eclipse SUMO: networks, the simulation and its windows."""
