"""Scripted use-case scenarios run in simulation with the simulated operator."""
