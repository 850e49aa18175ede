"""The digital twin: torsional lumped models of the rig with clearances, solvers, modal analysis."""

from twin.errors import TwinError

__all__ = ["TwinError"]
