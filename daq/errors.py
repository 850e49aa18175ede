"""Error hierarchy of the daq package: one root (a RigtwinError), a few subclasses by scenario."""

from __future__ import annotations

from rigtwin.errors import RigtwinError


class DaqError(RigtwinError):
    """Root of every error raised by :mod:`daq` (under the project root, RigtwinError)."""


class DbcError(DaqError):
    """The DBC file cannot be loaded or lacks what the rig needs."""


class BusError(DaqError):
    """A CAN bus cannot be opened, or failed while in use."""


class RecordingError(DaqError):
    """An MCAP recording cannot be written, read or is corrupt (message names the file)."""


class ConfigError(DaqError):
    """A command-line option, trigger or test configuration is invalid."""


class OutputError(ConfigError, RecordingError):
    """An output file cannot be created: it exists (no --force), is an input, or its directory
    is missing or not writable (message names the file). Both a configuration and a recording
    error, so callers catching either (as before this class existed) still do."""
