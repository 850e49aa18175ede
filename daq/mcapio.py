"""Read rig recordings: raw frames, decoded samples, events, metadata and a summary.

Every failure to read (missing file, not MCAP, truncated, corrupt chunk) raises
:class:`RecordingError` naming the file; a truncated file points at ``rigtwin recover``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.reader import SeekingReader, make_reader

from daq.codec import DecodedSample
from daq.errors import RecordingError
from daq.schema import (
    EVENTS_TOPIC,
    RAW_TOPIC,
    SIGNALS_PREFIX,
    SUMMARY_METADATA,
    TEST_METADATA,
    RawFrame,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
# A garbled file makes the mcap reader (and zstd/lz4 below it) raise almost anything:
# McapError, struct.error, OverflowError, ZstdError, KeyError... all mean "corrupt" here.
_READ_ERRORS = (Exception,)


@dataclass(frozen=True)
class Event:
    """One record of the ``/events`` channel."""

    t_ns: int
    kind: str
    source: str = ""
    detail: str = ""
    data: dict[str, Any] = field(default_factory=dict)


def check_complete(path: str | Path) -> Path:
    """Raise :class:`RecordingError` unless ``path`` starts and ends with the MCAP magic."""
    p = Path(path)
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
            fh.seek(max(0, size - len(MCAP_MAGIC)))
            tail = fh.read(len(MCAP_MAGIC))
    except FileNotFoundError as exc:
        raise RecordingError(f"{p}: no such recording") from exc
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read: {exc.strerror}") from exc
    if head != MCAP_MAGIC:
        raise RecordingError(f"{p}: not an MCAP file (bad magic)")
    if size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC:
        raise RecordingError(f"{p}: truncated recording (no footer); "
                             f"rebuild it with 'rigtwin recover {p} OUT.mcap'")
    return p


@contextmanager
def open_recording(path: str | Path) -> Iterator[SeekingReader]:
    """A seeking reader on a complete recording; read errors become :class:`RecordingError`."""
    p = check_complete(path)
    fh: IO[bytes]
    with open(p, "rb") as fh:
        try:
            reader = make_reader(fh, validate_crcs=True)
            if not isinstance(reader, SeekingReader):  # pragma: no cover - files are seekable
                raise RecordingError(f"{p}: not seekable")
            if reader.get_summary() is None:
                raise RecordingError(f"{p}: recording has no summary section (corrupt); "
                                     f"try 'rigtwin recover {p} OUT.mcap'")
            yield reader
        except RecordingError:
            raise
        except _READ_ERRORS as exc:
            raise RecordingError(f"{p}: corrupt recording: {exc}") from exc


def iter_messages(
    path: str | Path, topics: Iterable[str] | None = None
) -> Iterator[tuple[str, int, int, bytes]]:
    """``(topic, log_time_ns, publish_time_ns, payload)`` in file order."""
    tlist = list(topics) if topics is not None else None
    with open_recording(path) as reader:
        try:
            for _schema, channel, msg in reader.iter_messages(topics=tlist, log_time_order=False):
                yield channel.topic, msg.log_time, msg.publish_time, msg.data
        except _READ_ERRORS as exc:
            raise RecordingError(f"{path}: corrupt recording: {exc}") from exc


def iter_raw(path: str | Path) -> Iterator[RawFrame]:
    """Every frame on ``/can/raw`` in receive order."""
    for _topic, _log, _pub, data in iter_messages(path, [RAW_TOPIC]):
        yield RawFrame.from_json(data)


def iter_samples(
    path: str | Path, messages: Iterable[str] | None = None
) -> Iterator[DecodedSample]:
    """Decoded samples of the given DBC messages (all when ``None``), in file order."""
    with open_recording(path) as reader:
        summary = reader.get_summary()
        assert summary is not None
        topics = sorted(c.topic for c in summary.channels.values()
                        if c.topic.startswith(SIGNALS_PREFIX))
    if messages is not None:
        wanted = {SIGNALS_PREFIX + m for m in messages}
        topics = [t for t in topics if t in wanted]
    if not topics:
        return
    skip = ("timestamp_ns", "rx_timestamp_ns")
    for topic, _log, _pub, data in iter_messages(path, topics):
        d = json.loads(data)
        if d.get("counter", 0) is None:
            del d["counter"]  # a message without a counter signal
        yield DecodedSample(
            message=topic[len(SIGNALS_PREFIX):],
            t_ns=int(d["timestamp_ns"]),
            rx_t_ns=int(d.get("rx_timestamp_ns", d["timestamp_ns"])),
            counter=None if d.get("counter") is None else int(d["counter"]),
            values={k: v for k, v in d.items() if k not in skip},
        )


def iter_events(path: str | Path) -> Iterator[Event]:
    for _topic, _log, _pub, data in iter_messages(path, [EVENTS_TOPIC]):
        d = json.loads(data)
        yield Event(int(d["timestamp_ns"]), str(d["kind"]), str(d.get("source", "")),
                    str(d.get("detail", "")), dict(d.get("data") or {}))


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Metadata records by name (the last one wins when a name repeats)."""
    with open_recording(path) as reader:
        return {m.name: dict(m.metadata) for m in reader.iter_metadata()}


def read_attachments(path: str | Path) -> dict[str, bytes]:
    with open_recording(path) as reader:
        return {a.name: bytes(a.data) for a in reader.iter_attachments()}


@dataclass(frozen=True)
class RecordingInfo:
    """What ``rigtwin info`` prints."""

    path: Path
    file_size_bytes: int
    channels: dict[str, int]
    message_count: int
    chunk_count: int
    start_ns: int | None
    end_ns: int | None
    frames: int
    dropped: dict[str, int]
    event_counts: dict[str, int]
    trigger_times_ns: tuple[int, ...]
    metadata: dict[str, dict[str, str]]
    attachments: tuple[str, ...]

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def to_json(self) -> dict[str, Any]:
        return {
            "path": str(self.path), "file_size_bytes": self.file_size_bytes,
            "channels": self.channels, "message_count": self.message_count,
            "chunk_count": self.chunk_count, "start_ns": self.start_ns, "end_ns": self.end_ns,
            "duration_s": self.duration_s, "frames": self.frames, "dropped": self.dropped,
            "dropped_total": self.dropped_total, "event_counts": self.event_counts,
            "trigger_times_ns": list(self.trigger_times_ns), "metadata": self.metadata,
            "attachments": list(self.attachments),
        }


def read_info(path: str | Path) -> RecordingInfo:
    """Channels and counts from the summary; drops and triggers from the events."""
    p = Path(path)
    with open_recording(p) as reader:
        summary = reader.get_summary()
        assert summary is not None
        stats = summary.statistics
        counts = dict(stats.channel_message_counts) if stats else {}
        channels = {c.topic: int(counts.get(cid, 0)) for cid, c in summary.channels.items()}
        try:
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = tuple(a.name for a in reader.iter_attachments())
        except _READ_ERRORS as exc:
            raise RecordingError(f"{p}: corrupt recording: {exc}") from exc
    dropped: dict[str, int] = {}
    kinds: dict[str, int] = {}
    triggers: list[int] = []
    for ev in iter_events(p):
        kinds[ev.kind] = kinds.get(ev.kind, 0) + 1
        if ev.kind == "gap" and isinstance(ev.data.get("dropped"), int):
            dropped[ev.source] = dropped.get(ev.source, 0) + ev.data["dropped"]
        elif ev.kind == "trigger":
            triggers.append(ev.t_ns)
    start, end = _raw_time_range(p)
    return RecordingInfo(
        path=p,
        file_size_bytes=p.stat().st_size,
        channels=channels,
        message_count=int(stats.message_count) if stats else sum(channels.values()),
        chunk_count=int(stats.chunk_count) if stats else len(summary.chunk_indexes),
        start_ns=start,
        end_ns=end,
        frames=channels.get(RAW_TOPIC, 0),
        dropped=dropped,
        event_counts=kinds,
        trigger_times_ns=tuple(triggers),
        metadata=metadata,
        attachments=attachments,
    )


def _raw_time_range(path: Path) -> tuple[int | None, int | None]:
    """Receive times of the first and last raw frame, via the message index."""
    with open_recording(path) as reader:
        try:
            first = next(reader.iter_messages(topics=[RAW_TOPIC]), None)
            last = next(reader.iter_messages(topics=[RAW_TOPIC], reverse=True), None)
        except _READ_ERRORS as exc:
            raise RecordingError(f"{path}: corrupt recording: {exc}") from exc
    return (first[2].log_time if first else None, last[2].log_time if last else None)


def read_test_metadata(path: str | Path) -> dict[str, str]:
    return read_metadata(path).get(TEST_METADATA, {})


def read_summary_metadata(path: str | Path) -> dict[str, str]:
    return read_metadata(path).get(SUMMARY_METADATA, {})
