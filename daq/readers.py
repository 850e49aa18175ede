"""Open a recording with the reader for its format: :func:`open_source`.

Above the readers (:mod:`daq.mcapio`, :mod:`daq.logsource`) and the interface they implement
(:mod:`daq.source`), so the readers may use the interface's records
(:class:`daq.source.DataGap`) without a cycle.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from daq.canfilter import CanFilters
from daq.errors import RecordingError
from daq.logsource import LogSource, log_format, supported_suffixes
from daq.mcapio import McapSource
from daq.source import RecordingSource


def open_source(path: str | Path, *, dbc: str | Path | None = None,
                channel_map: Mapping[str, str] | None = None,
                filters: CanFilters | None = None) -> RecordingSource:
    """The reader for ``path`` by its suffix: ``.mcap`` -> :class:`~daq.mcapio.McapSource`
    (decoded when recorded: ``dbc`` and ``channel_map`` do not apply, ``filters`` neither),
    a python-can log -> :class:`~daq.logsource.LogSource` decoded with ``dbc``. Errors name the
    file and the formats supported."""
    p = Path(path)
    if p.suffix.lower() == ".mcap":
        return McapSource(p)
    if log_format(p) is not None:
        return LogSource(p, dbc=dbc, channel_map=channel_map, filters=filters)
    if p.is_file():  # no known suffix: an MCAP by its magic, else say what is read
        with open(p, "rb") as fh:
            if fh.read(8) == b"\x89MCAP0\r\n":
                return McapSource(p)
    elif not p.exists():
        raise RecordingError(f"{p}: no such recording")
    raise RecordingError(f"{p}: unknown recording format {p.suffix or '(no suffix)'!r}; "
                         f"expected .mcap or a python-can log: {supported_suffixes()} "
                         "(optionally .gz)")
