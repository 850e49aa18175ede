"""The digital twin: torsional lumped models of the rig with clearances, solvers,
experiments, the measured-vs-simulated loop, the live twin and its views.

Layers, each importing only those below it: views -> analysis/live -> fit -> experiments ->
solvers, powertrain -> model (see docs/layout-plan.md; tools/check_imports.py checks it)."""

from twin.errors import TwinError

__all__ = ["TwinError"]
