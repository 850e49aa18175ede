"""Experiments by name: the rig's test plan (definitions: names, masses, rocking, durations,
shared with the emulator), the builders that turn it into solver inputs for a model (registry)
and the driving clunk event (clunk).

May import: twin.solvers, twin.powertrain, twin.model.
"""
