"""Rebuild a truncated or partly corrupt recording from its complete chunks.

The seeking reader needs the footer and summary, which a crashed recorder never wrote. The
stream reader walks the file from the start; every complete chunk (CRC-checked) is kept, a
corrupt chunk is skipped and counted, and the torn record at the end is dropped. Schemas,
channels, attachments and metadata are carried over; a fresh ``rigtwin.summary`` computed from
what was recovered replaces the lost one, with ``recovered = true``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from daq import mcapv1, mcapv2
from daq.errors import RecordingError
from daq.mcapopen import MCAP_MAGIC
from daq.outputs import check_output, exclusive_output
from daq.proto.batch import decode_raw_batch
from daq.schema import (
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    EVENTS_TOPIC,
    LOG_SCHEMA_NAME,
    RAW_BATCH_SCHEMA_NAME,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    SUMMARY_METADATA,
    Event,
)

# A torn or garbled record makes the mcap stream reader (and zstd/lz4 below it) raise almost
# anything (McapError, struct.error, OverflowError, ZstdError...): all mean "unreadable".
_TAIL_ERRORS = (Exception,)


@dataclass(frozen=True)
class RecoverResult:
    path: Path
    messages: int
    frames: int
    chunks: int
    bad_chunks: int
    truncated: bool
    start_ns: int | None
    end_ns: int | None

    def format(self) -> str:
        dur = 0.0 if self.start_ns is None or self.end_ns is None else \
            (self.end_ns - self.start_ns) / 1e9
        return (f"recovered {self.frames} frames ({self.messages} messages, {self.chunks} "
                f"chunks, {dur:.3f} s) into {self.path}"
                + (f"; skipped {self.bad_chunks} corrupt chunk(s), each marked by a gap event "
                   "('rigtwin info' lists them)" if self.bad_chunks else "")
                + ("" if self.truncated else "; input was complete"))


def recover(src: str | Path, dst: str | Path, *, force: bool = False,
            progress: Callable[[int], None] | None = None) -> RecoverResult:
    """Copy every readable record of ``src`` into a complete, indexed MCAP at ``dst``.

    ``dst`` must not exist (unless ``force``) and is never ``src`` itself, not even through a
    hard link (see :mod:`daq.outputs`). ``progress`` is told the bytes of ``src`` read, chunk
    by chunk (the file's size in all when it is read to its end).
    """
    src, dst = Path(src), Path(dst)
    check_output(dst, force=force, inputs=(src,), what="recovered recording")
    try:
        fin: IO[bytes] = open(src, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise RecordingError(f"{src}: cannot read: {exc.strerror}") from exc
    with fin:
        if fin.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"{src}: not an MCAP file (bad magic), nothing to recover")
        fin.seek(0)
        # only a RecordingError means nothing useful was written; an interrupt keeps the part
        with exclusive_output(dst, force=force, what="recovered recording",
                              remove_on=RecordingError) as fout:
            return _copy(src, fin, dst, fout, progress)


def _copy(src: Path, fin: IO[bytes], dst: Path, fout: IO[bytes],
          progress: Callable[[int], None] | None) -> RecoverResult:
    writer = Writer(fout, compression=CompressionType.ZSTD)
    writer.start(profile="rigtwin", library="rigtwin recover")
    schema_ids: dict[int, int] = {}
    schema_names: dict[int, str] = {}
    schema_data: dict[int, bytes] = {}
    # how the events channel is decoded and written: v1 JSON, or v2 foxglove.Log
    ev_decode: list[mcapv2.EventDecoder | None] = []
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    encodings: dict[int, str] = {}
    metadata: list[Metadata] = []
    messages = frames = chunks = bad = 0
    start = end = None
    dropped: dict[str, int] = {}
    triggers: list[int] = []
    kinds: dict[str, int] = {}
    truncated = True
    batched_raw: set[int] = set()  # source channel ids of batched raw frames

    def on_record(rec: object) -> None:
        nonlocal messages, frames, start, end
        if isinstance(rec, Schema):
            schema_names[rec.id] = rec.name
            schema_data[rec.id] = rec.data
            if rec.id not in schema_ids:
                schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.topic in (RAW_TOPIC, EVENTS_TOPIC):
                v2 = rec.message_encoding == "protobuf"
                want = RAW_SCHEMA_NAME if rec.topic == RAW_TOPIC else \
                    LOG_SCHEMA_NAME if v2 else EVENT_SCHEMA_NAME
                have = schema_names.get(rec.schema_id, "(none)")
                if v2 and rec.topic == RAW_TOPIC and have == RAW_BATCH_SCHEMA_NAME:
                    batched_raw.add(rec.id)  # the batched layout: frames counted per batch
                elif have != want or rec.message_encoding not in ("json", "protobuf"):
                    raise RecordingError(
                        f"{src}: channel {rec.topic} has schema {have!r} "
                        f"({rec.message_encoding} encoding), not {want!r}: not a "
                        "rigtwin recording, nothing recovered")
                if rec.topic == EVENTS_TOPIC and not ev_decode and \
                        (not v2 or rec.schema_id in schema_data):
                    ev_decode.append(mcapv2.EventDecoder(schema_data[rec.schema_id])
                                     if v2 else None)
            if rec.id not in channel_ids:
                if rec.schema_id != 0 and rec.schema_id not in schema_ids:
                    return  # its schema was in a lost chunk
                channel_ids[rec.id] = writer.register_channel(
                    rec.topic, rec.message_encoding,
                    schema_ids.get(rec.schema_id, 0), dict(rec.metadata))
                topics[rec.id] = rec.topic
                encodings[rec.id] = rec.message_encoding
        elif isinstance(rec, Message):
            cid = channel_ids.get(rec.channel_id)
            if cid is None:
                return  # its channel record was in a lost chunk
            writer.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            messages += 1
            topic = topics[rec.channel_id]
            if topic == RAW_TOPIC and rec.channel_id in batched_raw:
                try:
                    t = decode_raw_batch(rec.data).t_ns
                except _TAIL_ERRORS:
                    return  # copied; not counted
                if t.size:
                    frames += int(t.size)
                    lo, hi = int(t.min()), int(t.max())
                    start = lo if start is None else min(start, lo)
                    end = hi if end is None else max(end, hi)
            elif topic == RAW_TOPIC:
                frames += 1
                start = rec.log_time if start is None else min(start, rec.log_time)
                end = rec.log_time if end is None else max(end, rec.log_time)
            elif topic == EVENTS_TOPIC:
                _count_event(rec.data, ev_decode[0] if ev_decode else None, dropped,
                             triggers, kinds)
        elif isinstance(rec, Attachment):
            writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                                  rec.data)
        elif isinstance(rec, Metadata):
            if rec.name != SUMMARY_METADATA:
                writer.add_metadata(rec.name, dict(rec.metadata))
            else:
                metadata.append(rec)

    lost: list[tuple[int, int, str]] = []  # (start, end, reason) of every skipped chunk
    reader = StreamReader(fin, emit_chunks=True, validate_crcs=False)
    told = 0  # bytes of src told to progress

    def tell() -> None:
        nonlocal told
        if progress is not None:
            pos = fin.tell()
            if pos > told:
                progress(pos - told)
                told = pos

    try:
        for rec in reader.records:
            if isinstance(rec, Chunk):
                tell()
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except _TAIL_ERRORS as exc:
                    bad += 1
                    lost.append((rec.message_start_time, rec.message_end_time,
                                 f"{type(exc).__name__}: {exc}"))
                    continue
                chunks += 1
                for r in inner:
                    on_record(r)
            else:
                on_record(rec)
    except RecordingError:
        raise  # a foreign file: not ours to rebuild
    except _TAIL_ERRORS:
        pass  # the torn tail of a crashed recording
    else:
        truncated = False
    tell()
    if messages == 0 and not channel_ids:
        writer.finish()
        raise RecordingError(f"{src}: no complete chunk to recover")
    # the hole a skipped chunk leaves must stay visible: one gap event each (daq.source)
    ev_cid = next((cid for sid, cid in channel_ids.items() if topics[sid] == EVENTS_TOPIC),
                  None)
    # written in the format of the file's events channel; none survived: the raw frames'
    v1 = (ev_decode[0] is None) if ev_decode else \
        "protobuf" not in {e for cid, e in encodings.items() if topics[cid] == RAW_TOPIC}
    if lost and ev_cid is None:
        if v1:
            sid = writer.register_schema(EVENT_SCHEMA_NAME, "jsonschema",
                                         json.dumps(EVENT_SCHEMA).encode())
            ev_cid = writer.register_channel(EVENTS_TOPIC, "json", sid)
        else:
            sid = writer.register_schema(LOG_SCHEMA_NAME, "protobuf", mcapv2.log_schema())
            ev_cid = writer.register_channel(EVENTS_TOPIC, "protobuf", sid)
    for lo, hi, why in lost:
        detail = (f"chunk skipped by 'rigtwin recover' ({why}): data from {lo} to {hi} ns "
                  f"({(hi - lo) / 1e9:.3f} s) lost")
        ev = Event(lo, "gap", "recover", detail,
                   {"reason": "lost chunk", "start_ns": lo, "end_ns": hi})
        payload = mcapv1.event_json(ev) if v1 else mcapv2.event_bytes(ev)
        assert ev_cid is not None
        writer.add_message(ev_cid, lo, payload, lo, 0)
        kinds["gap"] = kinds.get("gap", 0) + 1
    summary = {
        "frames": str(frames),
        "dropped_total": str(sum(dropped.values())),
        "dropped": json.dumps(dropped),
        "event_counts": json.dumps(kinds),
        "start_ns": "" if start is None else str(start),
        "end_ns": "" if end is None else str(end),
        "duration_s": "0" if start is None or end is None else f"{(end - start) / 1e9:.9f}",
        "trigger_time_ns": str(triggers[0]) if triggers else "",
        "trigger_times_ns": json.dumps(triggers),
        "recovered": "true" if truncated or bad else "false",
        "recovered_from": str(src),
        "bad_chunks": str(bad),
        "lost_spans_ns": json.dumps([[lo, hi] for lo, hi, _ in lost]),
    }
    if metadata and not truncated:
        summary = {**dict(metadata[-1].metadata), "recovered_from": str(src)}
    writer.add_metadata(SUMMARY_METADATA, summary)
    writer.finish()
    return RecoverResult(dst, messages, frames, chunks, bad, truncated, start, end)


def _count_event(data: bytes, decoder: mcapv2.EventDecoder | None, dropped: dict[str, int],
                 triggers: list[int], kinds: dict[str, int]) -> None:
    try:
        ev = mcapv1.event(data) if decoder is None else decoder.event(data)
    except _TAIL_ERRORS:
        return  # an event we cannot read is still copied; it just is not counted
    kinds[ev.kind] = kinds.get(ev.kind, 0) + 1
    if ev.kind == "gap":
        lost = ev.data.get("dropped")
        if isinstance(lost, int):
            dropped[ev.source] = dropped.get(ev.source, 0) + lost
    elif ev.kind == "trigger":
        triggers.append(ev.t_ns)
