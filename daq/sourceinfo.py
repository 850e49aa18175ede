"""``rigtwin info`` for any recording: :func:`recording_info`.

An MCAP file is summarised by :func:`daq.mcapinfo.read_info` (its summary section, every chunk
checked); any other :class:`daq.source.RecordingSource` (a python-can log) by streaming it:
the frames counted per topic as an import would write them, the events decoded as a live
recording would hold them. A log has no chunks (``chunk_count`` 0, nothing damaged).
"""

from __future__ import annotations

from pathlib import Path

from daq.canfilter import CanFilters
from daq.errors import RecordingError
from daq.mcapinfo import RecordingInfo, read_info, tally_events
from daq.mcapio import McapSource
from daq.readers import open_source
from daq.schema import EVENTS_TOPIC, RAW_TOPIC, SIGNALS_PREFIX
from daq.source import RecordingSource, data_gaps


def recording_info(path: str | Path, *, dbc: str | Path | None = None,
                   filters: CanFilters | None = None, verify: bool = True) -> RecordingInfo:
    """The summary of ``path``, whatever its format (``dbc``/``filters``: logs only;
    ``verify``: MCAP only, :func:`daq.mcapinfo.read_info`)."""
    p = Path(path)
    with open_source(p, dbc=dbc, filters=filters) as src:
        if not isinstance(src, McapSource):
            return source_info(src)
    return read_info(p, verify=verify)  # MCAP: its own summary section


def source_info(src: RecordingSource) -> RecordingInfo:
    """Stream ``src`` (three passes: frames, samples, events) into a RecordingInfo."""
    frames = 0
    for _f in src.frames():
        frames += 1
    per_message: dict[str, int] = {}
    for s in src.samples():
        per_message[s.message] = per_message.get(s.message, 0) + 1
    events = list(src.events())
    kinds, counters, triggers = tally_events(events)
    channels = {RAW_TOPIC: frames, EVENTS_TOPIC: len(events),
                **{SIGNALS_PREFIX + m: n for m, n in sorted(per_message.items())}}
    start, end = src.time_range_ns()
    try:
        size = src.path.stat().st_size
    except OSError as exc:
        raise RecordingError(f"{src.path}: cannot read: {exc.strerror}") from exc
    return RecordingInfo(
        path=src.path, file_size_bytes=size, channels=channels,
        message_count=sum(channels.values()), chunk_count=0, start_ns=start, end_ns=end,
        frames=frames, dropped=dict(counters["dropped"]), event_counts=kinds,
        trigger_times_ns=tuple(triggers),
        metadata=src.metadata(), attachments=(),
        counters={k: v for k, v in counters.items() if v},
        gaps=tuple(data_gaps(events)),
    )
