"""Error hierarchy of the twin package: one root (a RigtwinError), a few subclasses by scenario."""

from __future__ import annotations

from rigtwin.errors import RigtwinError


class TwinError(RigtwinError):
    """Root of every error raised by :mod:`twin` (under the project root, RigtwinError)."""


class ParameterError(TwinError):
    """A parameter file or parameter value is invalid (message names file, key and problem)."""


class ModelError(TwinError):
    """A model cannot be assembled or is inconsistent (bad coordinate, non-symmetric K, ...)."""


class SolverError(TwinError):
    """A solver failed or was asked for something it cannot do."""


class ExperimentError(TwinError):
    """An experiment is unknown or badly configured."""


class MeasurementError(TwinError):
    """A recording cannot be turned into a measured test (message names the file and what)."""


class OutputError(TwinError):
    """An output (report, dashboard recording) could not be written (message names the file)."""


class ViewerError(TwinError):
    """The rerun binary is missing, or a viewer or its server did not come up."""
