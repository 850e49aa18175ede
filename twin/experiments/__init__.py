"""Experiments by name: the rig's free-vibration tests and the driving events, as inputs for the
solvers.

May import: twin.solvers, twin.powertrain, twin.model.
"""
