"""Open a recording with the reader for its format: :func:`open_source`.

Above the readers (:mod:`daq.mcapio`) and the interface they implement (:mod:`daq.source`), so
the readers may use the interface's records (:class:`daq.source.DataGap`) without a cycle.
"""

from __future__ import annotations

from pathlib import Path

from daq.mcapio import McapSource
from daq.source import RecordingSource


def open_source(path: str | Path) -> RecordingSource:
    """The reader for ``path`` (only rigtwin MCAP today); errors name the file."""
    return McapSource(path)
