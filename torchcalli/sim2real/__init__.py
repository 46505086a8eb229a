"""Sim-to-real diagnosis: where, why and by how much the written character differs.

Given what the optimiser simulated for a character and a scan of what the robot
(or the simulated twin world) really wrote, :mod:`torchcalli.sim2real.where`
registers the scan onto the simulation and measures the gap per character,
stroke, stroke part and along each stroke's width; other modules of this package
name the unmodelled effect that explains the gap and how far modelling it
shrinks it.
"""
