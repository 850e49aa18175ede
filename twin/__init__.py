"""The digital twin: torsional lumped models of the rig with clearances, solvers,
experiments, the measured-vs-simulated loop, the live twin and its views.

Layers, each importing only those below it: views -> live -> analysis -> fit -> experiments ->
solvers, powertrain -> model -> twin.errors; analysis, live and views also read daq (see
docs/architecture.md; tools/check_imports.py checks it). This module imports twin.errors only."""

from twin.errors import TwinError

__all__ = ["TwinError"]
