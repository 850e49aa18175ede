"""What ``rigtwin info`` reports about a recording: :func:`read_info` (either format).

Re-exported by :mod:`daq.mcapio`, where callers find it.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daq.codec import COUNTER_KINDS
from daq.errors import RecordingError
from daq.mcapchunks import ChunkDamage
from daq.mcapchunks import why as _why
from daq.mcapio import Event, McapSource, counter_kind
from daq.mcapopen import _READ_ERRORS
from daq.schema import EVENTS_TOPIC, RAW_TOPIC, SUMMARY_METADATA
from daq.source import DataGap, data_gaps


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
    #: kind (COUNTER_KINDS) -> message -> count; "dropped" counts frames, the others events
    counters: dict[str, dict[str, int]] = field(default_factory=dict)
    gaps: tuple[DataGap, ...] = ()
    damaged: tuple[ChunkDamage, ...] = ()
    verify_s: float = 0.0  # wall time of the CRC and decompression check of every chunk
    verified: bool = True  # every chunk checked (False: only those read for the events)
    format_version: int = 1  # 1: JSON messages, 2: protobuf (daq.schema)
    layout: str = "per-sample"  # format 2: per-sample or batched (channel counts: batches)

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
            "attachments": list(self.attachments), "counters": self.counters,
            "gaps": [g.to_json() for g in self.gaps],
            "damaged_chunks": [{"offset": d.offset, "start_ns": d.start_ns,
                                "end_ns": d.end_ns, "reason": d.reason} for d in self.damaged],
            "verify_s": self.verify_s, "verified": self.verified,
            "format_version": self.format_version, "layout": self.layout,
        }


def tally_events(events: Iterable[Event]) -> tuple[dict[str, int], dict[str, dict[str, int]],
                                                   list[int]]:
    """Events counted by kind; counter anomalies per kind and message (dropped frames by number,
    a time gap's dropped frames added to them); trigger times in order."""
    kinds: dict[str, int] = {}
    triggers: list[int] = []
    counters: dict[str, dict[str, int]] = {k: {} for k in COUNTER_KINDS}
    for ev in events:
        kinds[ev.kind] = kinds.get(ev.kind, 0) + 1
        ck = counter_kind(ev)
        if ck is not None:
            n = int(ev.data.get("dropped", 0)) if ck == "dropped" else 1
            counters[ck][ev.source] = counters[ck].get(ev.source, 0) + n
            if ck == "time_gaps" and int(ev.data.get("dropped", 0)) > 0:
                dr = counters["dropped"]
                dr[ev.source] = dr.get(ev.source, 0) + int(ev.data["dropped"])
        elif ev.kind == "trigger":
            triggers.append(ev.t_ns)
    return kinds, counters, triggers


def read_info(path: str | Path, *, verify: bool = True) -> RecordingInfo:
    """Channels and counts from the summary; drops, gaps, triggers from the events (those in
    damaged chunks are lost and the damage is listed instead).

    ``verify`` CRC-checks and decompresses every chunk (seconds per hour of recording);
    without it only the chunks holding events and the first and last ones are read (and
    checked): ``damaged`` lists what those reads found, ``verified`` is False.
    """
    with McapSource(path) as src:
        summary = src.summary
        stats = summary.statistics
        counts = dict(stats.channel_message_counts) if stats else {}
        channels = {c.topic: int(counts.get(cid, 0)) for cid, c in summary.channels.items()}
        if RAW_TOPIC in channels:
            src._check_schema(RAW_TOPIC)
        metadata = src.metadata()
        try:
            attachments = tuple(a.name for a in src._reader.iter_attachments())
        except _READ_ERRORS as exc:
            raise RecordingError(f"{src.path}: corrupt attachment index: {_why(exc)}") from exc
        t0 = time.perf_counter()
        damaged = src.verify() if verify else []
        verify_s = time.perf_counter() - t0
        events = list(src.events(skip_damaged=True)) if EVENTS_TOPIC in channels else []
        start, end = src.time_range_ns(skip_damaged=True)
        version = src.format_version
        layout = src.layout
        frames = channels.get(RAW_TOPIC, 0)
        if layout == "batched":  # the channel counts are batches: the recorder's count
            told = metadata.get(SUMMARY_METADATA, {}).get("frames", "")
            frames = int(told) if told.isdigit() else sum(1 for _ in src.frames())
        if not verify:  # what the reads above found (each chunk read is CRC-checked)
            seen: dict[int, ChunkDamage] = {d.offset: d for d in src.damage}
            damaged = sorted(seen.values(), key=lambda d: d.offset)
    kinds, counters, triggers = tally_events(events)
    p = Path(path)
    return RecordingInfo(
        path=p,
        file_size_bytes=p.stat().st_size,
        channels=channels,
        message_count=int(stats.message_count) if stats else sum(channels.values()),
        chunk_count=int(stats.chunk_count) if stats else len(summary.chunk_indexes),
        start_ns=start,
        end_ns=end,
        frames=frames,
        dropped=dict(counters["dropped"]),
        event_counts=kinds,
        trigger_times_ns=tuple(triggers),
        metadata=metadata,
        attachments=attachments,
        counters={k: v for k, v in counters.items() if v},
        gaps=tuple(data_gaps(events)),
        damaged=tuple(damaged),
        verify_s=verify_s,
        verified=verify,
        format_version=version,
        layout=layout,
    )
