"""Read rig recordings: raw frames, decoded samples, events, metadata and a summary.

Every failure to read (missing file, not MCAP, truncated, corrupt chunk) raises
:class:`RecordingError` naming the file; a truncated file points at ``rigtwin recover``.
"""

from __future__ import annotations

import contextlib
import heapq
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import can
import numpy as np
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader, make_reader
from mcap.records import Chunk, ChunkIndex
from mcap.summary import Summary

from daq import mcapv1, mcapv2
from daq.codec import DecodedSample
from daq.codec import counter_kind as _counter_kind
from daq.errors import RecordingError
from daq.mcapchunks import ChunkDamage, Msg
from daq.mcapchunks import ChunkError as _ChunkError
from daq.mcapchunks import decompress as _decompress
from daq.mcapchunks import iwalk as _iwalk
from daq.mcapchunks import walk as _walk
from daq.mcapchunks import why as _why
from daq.mcapcolumns import batch_columns, signal_columns
from daq.mcapindexed import indexed_records
from daq.mcapopen import _READ_ERRORS, check_complete, open_recording
from daq.schema import (
    EVENTS_TOPIC,
    LOG_SCHEMA_NAME,
    RAW_BATCH_SCHEMA_NAME,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    SIGNAL_BATCH_SCHEMA_PREFIX,
    SIGNAL_SCHEMA_PREFIX,
    SIGNALS_PREFIX,
    SUMMARY_METADATA,
    TEST_METADATA,
    Event,
    RawFrame,
)
from daq.source import sample_table

# what a payload that does not fit its schema raises (json, upb's DecodeError is a ValueError...)
_PAYLOAD_ERRORS = (ValueError, KeyError, TypeError, IndexError, DecodeError)
# the v1 decoders' markers in McapSource._decoders (module functions, not objects)
_V1 = ("v1 raw", "v1 events", "v1 signals")
_BATCHED = (mcapv2.RawBatchDecoder, mcapv2.SampleBatchDecoder)
#: the longest time span of the items of one batch message that a reader allows for (the
#: recorder's windows are 50 ms of receive time; sample times lag that by the latency)
BATCH_SPAN_NS = 2_000_000_000

__all__ = ["Event", "McapSource", "check_complete", "iter_events", "iter_messages", "iter_raw",
           "iter_samples", "open_recording"]


_Msg = Msg
# (log_time, position, message): a heap entry; the position keeps file order on ties
_Queued = tuple[int, int, "_Msg"]


class McapSource:
    """A rigtwin MCAP recording as time-ordered streams (see :mod:`daq.source`).

    Only the chunks overlapping the requested topics and time window are read, one at a time:
    a message is handed out once no chunk still unread can hold an earlier one, so memory is
    bounded by the chunks that overlap in time (the recorder writes them in time order), not
    by the file. Every chunk read is CRC-checked; a bad one raises :class:`RecordingError`
    naming the file and the damaged time span.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = check_complete(path)
        try:
            self._fh: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot read: {exc.strerror}") from exc
        try:
            reader = make_reader(self._fh, validate_crcs=True)
            summary = reader.get_summary() if isinstance(reader, SeekingReader) else None
        except _READ_ERRORS as exc:
            self._fh.close()
            raise RecordingError(f"{self.path}: corrupt recording (unreadable summary): "
                                 f"{_why(exc)}; try 'rigtwin recover {self.path} OUT.mcap'"
                                 ) from exc
        if summary is None:
            self._fh.close()
            raise RecordingError(f"{self.path}: recording has no summary section (corrupt); "
                                 f"try 'rigtwin recover {self.path} OUT.mcap'")
        assert isinstance(reader, SeekingReader)
        self._reader = reader
        self.summary: Summary = summary
        self._topics = {cid: c.topic for cid, c in summary.channels.items()}
        self._decoders: dict[int, Any] = {}
        self.damage: list[ChunkDamage] = []  # filled by verify() and skip-mode reads

    def __enter__(self) -> McapSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the file; safe twice."""
        self._fh.close()

    # ----------------------------------------------------------------- channels
    def _decoder(self, cid: int) -> Any:
        """The payload decoder of channel ``cid`` for its topic, by encoding and schema (v1
        JSON or v2 protobuf; built once per channel). A channel of ours with another schema
        means the payloads mean something else: RecordingError."""
        dec = self._decoders.get(cid)
        if dec is not None:
            return dec
        c = self.summary.channels[cid]
        schema = self.summary.schemas.get(c.schema_id)
        name = schema.name if schema is not None else "(none)"
        enc = c.message_encoding
        topic = c.topic
        batched = False
        if topic == RAW_TOPIC:
            expected = {"json": RAW_SCHEMA_NAME, "protobuf": RAW_SCHEMA_NAME}
            batched = name == RAW_BATCH_SCHEMA_NAME and enc == "protobuf"
        elif topic == EVENTS_TOPIC:
            expected = {"json": name, "protobuf": LOG_SCHEMA_NAME}  # v1: any JSON schema
        else:
            expected = {"json": name,
                        "protobuf": SIGNAL_SCHEMA_PREFIX + topic[len(SIGNALS_PREFIX):]}
            batched = enc == "protobuf" and \
                name == SIGNAL_BATCH_SCHEMA_PREFIX + topic[len(SIGNALS_PREFIX):]
        if not batched and (expected.get(enc) != name or (schema is None and enc == "protobuf")):
            raise RecordingError(
                f"{self.path}: channel {topic} has schema {name!r} ({enc} encoding), not "
                f"{expected.get('protobuf')!r} (protobuf) or a JSON schema: not a rigtwin "
                "recording")
        try:
            if enc == "json":
                dec = _V1[0 if topic == RAW_TOPIC else 1 if topic == EVENTS_TOPIC else 2]
            elif batched and topic == RAW_TOPIC:
                dec = mcapv2.RawBatchDecoder(schema.data)  # type: ignore[union-attr]
            elif batched:
                dec = mcapv2.SampleBatchDecoder(topic[len(SIGNALS_PREFIX):], name,
                                                schema.data)  # type: ignore[union-attr]
            elif topic == RAW_TOPIC:
                dec = mcapv2.RawDecoder(schema.data)  # type: ignore[union-attr]
            elif topic == EVENTS_TOPIC:
                dec = mcapv2.EventDecoder(schema.data)  # type: ignore[union-attr]
            else:
                dec = mcapv2.SampleDecoder(topic[len(SIGNALS_PREFIX):], name,
                                           schema.data)  # type: ignore[union-attr]
        except _READ_ERRORS as exc:  # a FileDescriptorSet protobuf cannot build
            raise RecordingError(f"{self.path}: channel {topic}: unusable protobuf schema "
                                 f"{name!r}: {_why(exc)}") from exc
        self._decoders[cid] = dec
        return dec

    def _check_schema(self, topic: str) -> None:
        """Every channel of ``topic`` carries a schema this reader decodes."""
        for cid, t in self._topics.items():
            if t == topic:
                self._decoder(cid)

    @property
    def format_version(self) -> int:
        """2 when the raw frames (or else any channel of ours) are protobuf, else 1."""
        encs = {c.message_encoding for c in self.summary.channels.values()
                if c.topic == RAW_TOPIC} or {
            c.message_encoding for c in self.summary.channels.values()
            if c.topic == EVENTS_TOPIC or c.topic.startswith(SIGNALS_PREFIX)}
        return 2 if "protobuf" in encs else 1

    @property
    def layout(self) -> str:
        """``batched`` when any channel of ours has a batch schema, else ``per-sample``."""
        for cid, t in self._topics.items():
            if t == RAW_TOPIC or t.startswith(SIGNALS_PREFIX):
                with contextlib.suppress(RecordingError):
                    if isinstance(self._decoder(cid), _BATCHED):
                        return "batched"
        return "per-sample"

    def _widen(self, topics: Iterable[str], start_ns: int | None) -> int | None:
        """The log-time start to read from for items at ``start_ns``: a batch message's log
        time is its earliest item, so a batch reaching into the window may start earlier."""
        if start_ns is None:
            return None
        ids = self._ids(topics)
        if any(isinstance(self._decoder(c), _BATCHED) for c in ids):
            return start_ns - BATCH_SPAN_NS
        return start_ns

    def _ids(self, topics: Iterable[str]) -> set[int]:
        wanted = set(topics)
        return {cid for cid, t in self._topics.items() if t in wanted}

    def signal_messages(self) -> list[str]:
        return sorted(t[len(SIGNALS_PREFIX):] for t in self._topics.values()
                      if t.startswith(SIGNALS_PREFIX))

    # ----------------------------------------------------------------- chunks
    def _chunks(self, ids: set[int] | None, start_ns: int | None,
                end_ns: int | None) -> list[ChunkIndex]:
        out = []
        for ci in self.summary.chunk_indexes:
            if ids is not None and ci.message_index_offsets and \
                    not ids.intersection(ci.message_index_offsets):
                continue
            if start_ns is not None and ci.message_end_time < start_ns:
                continue
            if end_ns is not None and ci.message_start_time >= end_ns:
                continue
            out.append(ci)
        return sorted(out, key=lambda c: (c.message_start_time, c.chunk_start_offset))

    def _read_chunk(self, ci: ChunkIndex, ids: set[int] | None = None,
                    lazy: bool = False) -> Iterable[_Msg]:
        """The messages of one chunk (of channels ``ids``; all when None), CRC-checked.

        The records are walked with ``struct`` rather than mcap's ``breakup_chunk``, which
        builds an object per record and costs ~12 µs each: too slow to stream 4 kHz of frames.
        """
        data = self.chunk_bytes(ci)
        try:
            if ids:  # a few channels (the events): straight to them via the message index
                found = indexed_records(self.read_at, ci, data, ids)
                if found is not None:
                    return found
            return _walk(data, ids) if not lazy else _iwalk(data, ids)
        except _READ_ERRORS as exc:
            raise _ChunkError(ChunkDamage(ci.chunk_start_offset, ci.message_start_time,
                                          ci.message_end_time, _why(exc))) from exc

    def chunk_bytes(self, ci: ChunkIndex) -> bytes:
        """The records of one chunk, decompressed and CRC-checked (ChunkError if damaged)."""
        try:
            self._fh.seek(ci.chunk_start_offset + 1 + 8)  # past opcode and record length
            chunk = Chunk.read(ReadDataStream(self._fh))
            data = _decompress(chunk)
            if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
                raise RecordingError(f"chunk CRC mismatch (stored {chunk.uncompressed_crc:#010x}"
                                     f", computed {zlib.crc32(data):#010x})")
            return data
        except _READ_ERRORS as exc:
            raise _ChunkError(ChunkDamage(ci.chunk_start_offset, ci.message_start_time,
                                          ci.message_end_time, _why(exc))) from exc

    def read_at(self, offset: int, size: int) -> bytes:
        """``size`` bytes of the file from ``offset`` (message index records)."""
        self._fh.seek(offset)
        return self._fh.read(size)

    def _damaged(self, d: ChunkDamage) -> RecordingError:
        return RecordingError(
            f"{self.path}: corrupt chunk at byte {d.offset} (data from {d.start_ns} to "
            f"{d.end_ns} ns, {(d.end_ns - d.start_ns) / 1e9:.3f} s): {d.reason}; "
            f"'rigtwin recover {self.path} OUT.mcap' rebuilds the file without it")

    def verify(self) -> list[ChunkDamage]:
        """CRC-check and decompress every chunk; the damaged ones (also in ``damage``)."""
        self.damage = []
        for ci in sorted(self.summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            try:
                self._read_chunk(ci, set())  # structure only: no payload is kept
            except _ChunkError as exc:
                self.damage.append(exc.damage)
        return list(self.damage)

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None, *, skip_damaged: bool = False,
                 file_order: bool = False) -> Iterator[tuple[str, _Msg]]:
        """``(topic, message)`` with ``start_ns <= log_time < end_ns`` in log-time order
        (``file_order``: as written, which for frames and events is the order received).

        ``skip_damaged`` records a bad chunk in :attr:`damage` and goes on (``info``);
        otherwise it raises :class:`RecordingError`.
        """
        ids = self._ids(topics) if topics is not None else None
        if ids is not None and not ids:
            return
        heap: list[_Queued] = []
        pos = 0
        pop, push = heapq.heappop, heapq.heappush
        chunks = self._chunks(ids, start_ns, end_ns)
        if file_order:
            chunks.sort(key=lambda c: c.chunk_start_offset)
        names = self._topics
        for ci in chunks:
            while heap and (file_order or heap[0][0] < ci.message_start_time):
                q = pop(heap)
                yield names[q[2][0]], q[2]
            try:
                records = self._read_chunk(ci, ids, lazy=file_order)
                if file_order:  # no heap, one message at a time (play)
                    for m in records:
                        t = m[1]
                        if m[0] in names and (start_ns is None or t >= start_ns) and \
                                (end_ns is None or t < end_ns):
                            yield names[m[0]], m
                    continue
            except _ChunkError as exc:
                d = exc.damage if exc.damage.offset >= 0 else ChunkDamage(
                    ci.chunk_start_offset, ci.message_start_time, ci.message_end_time,
                    exc.damage.reason)
                if not skip_damaged:
                    raise self._damaged(d) from exc
                self.damage.append(d)
                continue
            for m in records:
                t = m[1]
                if (start_ns is not None and t < start_ns) or \
                        (end_ns is not None and t >= end_ns) or m[0] not in names:
                    continue
                pos += 1
                push(heap, (0 if file_order else t, pos, m))
        while heap:
            q = pop(heap)
            yield names[q[2][0]], q[2]

    # ----------------------------------------------------------------- typed streams
    def frames(self, start_ns: int | None = None,
               end_ns: int | None = None) -> Iterator[RawFrame]:
        yield from self._raw(start_ns, end_ns, False)  # type: ignore[misc]

    def bus_frames(self, start_ns: int | None = None,
                   end_ns: int | None = None) -> Iterator[tuple[int, can.Message]]:
        """``(t_ns, message)`` per raw frame as :meth:`frames`, built straight from the
        payload (no RawFrame in between: ``play`` decodes on the fly)."""
        yield from self._raw(start_ns, end_ns, True)  # type: ignore[misc]

    def _raw(self, start_ns: int | None, end_ns: int | None,
             bus: bool) -> Iterator[RawFrame | tuple[int, can.Message]]:
        """Raw frames in receive order; a batch is expanded into its frames."""
        self._check_schema(RAW_TOPIC)
        dec = self._decoder
        lo = self._widen([RAW_TOPIC], start_ns)
        for _topic, msg in self.messages([RAW_TOPIC], lo, end_ns, file_order=True):
            try:
                d = dec(msg[0])
                if isinstance(d, mcapv2.RawBatchDecoder):
                    for f in (d.bus_frames(msg[3]) if bus else d.frames(msg[3])):
                        t = f[0] if isinstance(f, tuple) else f.t_ns
                        if (start_ns is None or t >= start_ns) and (end_ns is None or t < end_ns):
                            yield f
                elif bus:
                    yield mcapv1.bus_frame(msg[3]) if d is _V1[0] else d.bus_frame(msg[3])
                else:
                    yield mcapv1.frame(msg[3]) if d is _V1[0] else d.frame(msg[3])
            except _PAYLOAD_ERRORS as exc:
                raise RecordingError(f"{self.path}: bad raw frame on {RAW_TOPIC} at "
                                     f"{msg[1]} ns: {exc!r}") from exc

    def samples(self, messages: Iterable[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None, *, file_order: bool = False
                ) -> Iterator[DecodedSample]:
        """By sample time (``file_order``: as written, the order the frames arrived)."""
        names = self.signal_messages()
        if messages is not None:
            wanted = set(messages)
            names = [m for m in names if m in wanted]
        for m in names:
            self._check_schema(SIGNALS_PREFIX + m)
        dec = self._decoder
        topics = [SIGNALS_PREFIX + m for m in names]
        # batches are expanded through a heap: a sample is handed out once no later message
        # can hold an earlier one (log time = a batch's earliest sample; file order: the
        # publish time = its window's first receive time, the key then the receive time)
        # ties (two messages at the same ns) by channel, i.e. DBC order, then position
        heap: list[tuple[int, int, int, DecodedSample]] = []
        pos = 0
        pop, push = heapq.heappop, heapq.heappush
        for topic, msg in self.messages(topics, self._widen(topics, start_ns), end_ns,
                                        file_order=file_order):
            bound = msg[2] if file_order else msg[1]
            while heap and heap[0][0] < bound:
                yield pop(heap)[3]
            try:
                d = dec(msg[0])
                if isinstance(d, mcapv2.SampleBatchDecoder):
                    for s in d.samples(msg[3]):
                        if (start_ns is None or s.t_ns >= start_ns) and \
                                (end_ns is None or s.t_ns < end_ns):
                            pos += 1
                            push(heap, (s.rx_t_ns if file_order else s.t_ns, msg[0], pos, s))
                    continue
                if d is _V1[2]:
                    one = mcapv1.sample(topic[len(SIGNALS_PREFIX):], msg[3])
                else:
                    one = d.sample(msg[1], msg[2], msg[3])
            except _PAYLOAD_ERRORS as exc:
                raise RecordingError(f"{self.path}: bad sample on {topic} at {msg[1]} "
                                     f"ns: {exc!r}") from exc
            if start_ns is not None and one.t_ns < start_ns:
                continue  # read from earlier for a batched channel of the same file
            while heap and heap[0][0] <= bound:
                yield pop(heap)[3]
            yield one
        while heap:
            yield pop(heap)[3]

    def signal_columns(self, message: str, start_ns: int | None = None,
                       end_ns: int | None = None) -> tuple[np.ndarray, tuple[str, ...],
                                                           np.ndarray]:
        """All samples of one message at once: ``(t_ns, signal names, values)``, ``t_ns``
        int64 of shape (n,), ``values`` float64 of shape (n_signals, n), by sample time."""
        return self.signal_table([message], start_ns, end_ns)[message]

    def signal_table(self, messages: Iterable[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None
                     ) -> dict[str, tuple[np.ndarray, tuple[str, ...], np.ndarray]]:
        """:meth:`signal_columns` of several messages (all when None) in one pass.

        Vectorised for format 2 (:mod:`daq.mcapcolumns`: each chunk decompressed once, one
        numpy gather per message); format 1 goes through :meth:`samples`. Memory: the
        arrays plus one decompressed chunk.
        """
        names = self.signal_messages() if messages is None else list(messages)
        out: dict[str, tuple[np.ndarray, tuple[str, ...], np.ndarray]] = {}
        fast: dict[int, mcapv2.SampleDecoder] = {}
        batched: dict[int, mcapv2.SampleBatchDecoder] = {}
        for m in names:
            topic = SIGNALS_PREFIX + m
            self._check_schema(topic)
            cids = [cid for cid, t in self._topics.items() if t == topic]
            dec = self._decoder(cids[0]) if len(cids) == 1 else None
            if isinstance(dec, mcapv2.SampleDecoder):
                fast[cids[0]] = dec
                continue
            if isinstance(dec, mcapv2.SampleBatchDecoder):
                batched[cids[0]] = dec
                continue
            # v1, or a topic on two channels: one object per sample
            out[m] = sample_table(self.samples([m], start_ns, end_ns)).get(
                m, (np.zeros(0, dtype=np.int64), (), np.zeros((0, 0))))
        for cid, (t, v) in signal_columns(self, fast, start_ns, end_ns).items():
            out[fast[cid].message] = (t, fast[cid].spec.signals, v)
        for cid, (t, v) in batch_columns(self, batched, start_ns, end_ns).items():
            out[batched[cid].message] = (t, batched[cid].spec.signals, v)
        return {m: out[m] for m in names if m in out}

    def events(self, *, skip_damaged: bool = False) -> Iterator[Event]:
        self._check_schema(EVENTS_TOPIC)
        dec = self._decoder
        for _topic, msg in self.messages([EVENTS_TOPIC], skip_damaged=skip_damaged,
                                         file_order=True):
            try:
                d = dec(msg[0])
                yield mcapv1.event(msg[3]) if d is _V1[1] else d.event(msg[3])
            except (*_PAYLOAD_ERRORS, AttributeError) as exc:
                raise RecordingError(f"{self.path}: bad event on {EVENTS_TOPIC} at "
                                     f"{msg[1]} ns: {exc!r}") from exc

    def metadata(self) -> dict[str, dict[str, str]]:
        try:
            return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        except _READ_ERRORS as exc:
            raise RecordingError(f"{self.path}: corrupt metadata: {_why(exc)}") from exc

    def attachments(self) -> dict[str, bytes]:
        try:
            return {a.name: bytes(a.data) for a in self._reader.iter_attachments()}
        except _READ_ERRORS as exc:
            raise RecordingError(f"{self.path}: corrupt attachment: {_why(exc)}") from exc

    def time_range_ns(self, *, skip_damaged: bool = False) -> tuple[int | None, int | None]:
        """Receive times of the first and last raw frame, reading only the end chunks."""
        ids = self._ids([RAW_TOPIC])
        cis = self._chunks(ids, None, None) if ids else []
        return (self._extreme(cis, ids, True, skip_damaged),
                self._extreme(cis, ids, False, skip_damaged))

    def _extreme(self, cis: list[ChunkIndex], ids: set[int], first: bool,
                 skip_damaged: bool) -> int | None:
        order = cis if first else sorted(cis, key=lambda c: c.message_end_time, reverse=True)
        best: int | None = None
        for ci in order:
            bound = ci.message_start_time if first else ci.message_end_time
            if best is not None and (bound > best if first else bound < best):
                break
            try:
                times = []
                for r in self._read_chunk(ci, ids):
                    d = self._decoder(r[0])
                    if isinstance(d, mcapv2.RawBatchDecoder):  # the batch's own times
                        try:
                            times += d.times(r[3]).tolist()
                        except _PAYLOAD_ERRORS as exc:
                            raise RecordingError(f"{self.path}: bad raw frame batch at {r[1]} "
                                                 f"ns: {exc}") from exc
                    else:
                        times.append(r[1])
            except _ChunkError as exc:
                if not skip_damaged:
                    raise self._damaged(exc.damage) from exc
                self.damage.append(exc.damage)
                continue
            if times:
                t = min(times) if first else max(times)
                best = t if best is None or (t < best if first else t > best) else best
        return best


def iter_messages(
    path: str | Path, topics: Iterable[str] | None = None
) -> Iterator[tuple[str, int, int, bytes]]:
    """``(topic, log_time_ns, publish_time_ns, payload)`` in log-time order, streamed."""
    with McapSource(path) as src:
        for topic, msg in src.messages(topics):
            yield topic, msg[1], msg[2], msg[3]


def iter_raw(path: str | Path) -> Iterator[RawFrame]:
    """Every frame on ``/can/raw`` in receive order, streamed."""
    with McapSource(path) as src:
        yield from src.frames()


def iter_samples(
    path: str | Path, messages: Iterable[str] | None = None
) -> Iterator[DecodedSample]:
    """Decoded samples of the given DBC messages (all when ``None``) in file (arrival) order,
    as the online twin saw them."""
    with McapSource(path) as src:
        yield from src.samples(messages, file_order=True)


def iter_events(path: str | Path) -> Iterator[Event]:
    with McapSource(path) as src:
        yield from src.events()


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Metadata records by name (the last one wins when a name repeats)."""
    with McapSource(path) as src:
        return src.metadata()


def read_attachments(path: str | Path) -> dict[str, bytes]:
    with McapSource(path) as src:
        return src.attachments()


def counter_kind(ev: Event) -> str | None:
    """Which counter kind (:data:`COUNTER_KINDS`) a codec ``gap`` event counts towards."""
    return _counter_kind(ev.kind, ev.data)


def read_test_metadata(path: str | Path) -> dict[str, str]:
    return read_metadata(path).get(TEST_METADATA, {})


def read_summary_metadata(path: str | Path) -> dict[str, str]:
    return read_metadata(path).get(SUMMARY_METADATA, {})
