"""Writing one MCAP recording file: channels in a fixed order, the encoders of a format
version (:class:`Encoders`: v2 protobuf by default, v1 JSON), timed chunks.

Private to :mod:`daq.recorder`, which decides what goes into which file.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import struct
import threading
import time
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any

import can
from mcap.records import MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

from daq import mcapv1, mcapv2
from daq.batchcodec import message_decoder
from daq.codec import Codec, CodecEvent, DecodedSample, counter_kind
from daq.errors import ConfigError, RecordingError
from daq.mcapbatch import BATCH_INTERVAL_NS, Batcher
from daq.mcapv1 import Item, raw_frame_json
from daq.proto.batch import raw_batch_file, sample_batch_file
from daq.proto.schemas import SignalSpec, descriptor_set
from daq.schema import (
    CONFIG_ATTACHMENT,
    DBC_ATTACHMENT,
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    EVENTS_TOPIC,
    FORMAT_KEY,
    FORMAT_VERSION,
    LAYOUT_KEY,
    LAYOUTS,
    LOG_SCHEMA_NAME,
    RAW_BATCH_SCHEMA_NAME,
    RAW_SCHEMA,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    SIGNAL_BATCH_SCHEMA_PREFIX,
    SUMMARY_METADATA,
    TEST_METADATA,
    signal_schema,
    signal_topic,
)
from daq.trigger import TriggerFire

__all__ = ["EVENTS", "RAW", "SIGNALS", "Encoders", "Item", "Sink", "raw_frame_json",
           "software_version"]

PROFILE = "rigtwin"
RAW = 0  # topic index of /can/raw in every sink
EVENTS = 1  # topic index of /events
SIGNALS = 2  # topic index of the first /signals/<MESSAGE>
FORMAT_VERSIONS = (1, 2)
#: every index, message indexes too, though they are ~40 % of a format-2 file (16 bytes per
#: message, uncompressed by the MCAP spec): Foxglove's indexed reader refuses a chunk that has
#: messages but no message index (@mcap/core ChunkCursor), and it takes the indexed path
#: whenever there is a chunk index. Our readers need neither (daq.mcapcolumns scans chunks).
INDEX_TYPES = IndexType.ALL


def software_version() -> str:
    """The installed distribution's version, as ``rigtwin.__version__`` reads it (daq imports no
    rigtwin module)."""
    try:
        return version("rigtwin")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "0.0.0+unknown"


class Encoders:
    """The per-item encoders of one format version (``daq.mcapv1`` JSON or ``daq.mcapv2``
    protobuf), and the schemas and channels that go with them; the recorder calls
    :meth:`raw`, :meth:`sample` and :meth:`event` per item whatever the version."""

    def __init__(self, codec: Codec, format_version: int = FORMAT_VERSION,
                 layout: str = LAYOUTS[0]) -> None:
        if format_version not in FORMAT_VERSIONS:
            raise ConfigError(f"recording format version {format_version}: expected one "
                                 f"of {', '.join(map(str, FORMAT_VERSIONS))}")
        if layout not in LAYOUTS or (format_version == 1 and layout != LAYOUTS[0]):
            raise ConfigError(f"recording layout {layout!r}: expected "
                              f"{' or '.join(LAYOUTS)} (batched needs format 2)")
        self.version = format_version
        self.layout = layout
        self.batched = layout == "batched"
        self.codec = codec
        self.specs = mcapv2.codec_specs(codec)
        #: vectorised decoders of the batched layout (None: cantools per frame)
        self.decoders = {m.name: message_decoder(m) for m in codec.db.messages} \
            if layout == "batched" else {}
        self.raw: Callable[[can.Message, int, str], Any]
        self.event: Callable[[CodecEvent], bytes]
        self.sample: Callable[[DecodedSample], Item]
        self.sample_with_data: Callable[[DecodedSample, bytes], Item] | None = None
        if self.batched:
            # the sink's Batcher encodes a whole window at once: the items carry the
            # message and the sample themselves, not bytes
            self.raw = _frame_ref
            self.event = mcapv2.event_bytes
            ref = _SampleRef(self.specs)
            self.sample = ref.item
            self.sample_with_data = ref.with_data
        elif format_version == 1:
            self.raw = mcapv1.raw_frame_json
            self.event = mcapv1.event_json
            self.sample = mcapv1.JsonSampleEncoder(codec, SIGNALS).encode
        else:
            self.raw = mcapv2.RawEncoder().encode
            self.event = mcapv2.event_bytes
            self.sample = mcapv2.SampleEncoder(self.specs, SIGNALS).encode

    def register(self, w: Writer) -> list[int]:
        """Schemas and channels in the fixed order RAW, EVENTS, SIGNALS...; their ids."""
        if self.version == 1:
            raw_sid = w.register_schema(RAW_SCHEMA_NAME, "jsonschema",
                                        json.dumps(RAW_SCHEMA).encode())
            ev_sid = w.register_schema(EVENT_SCHEMA_NAME, "jsonschema",
                                       json.dumps(EVENT_SCHEMA).encode())
            ids = [w.register_channel(RAW_TOPIC, "json", raw_sid),
                   w.register_channel(EVENTS_TOPIC, "json", ev_sid)]
            for info in self.codec.messages.values():
                schema = signal_schema(info.name, info.units)
                sid = w.register_schema(schema["title"], "jsonschema",
                                        json.dumps(schema).encode())
                ids.append(w.register_channel(signal_topic(info.name), "json", sid))
            return ids
        if self.batched:
            raw_sid = w.register_schema(RAW_BATCH_SCHEMA_NAME, "protobuf",
                                        descriptor_set(raw_batch_file()))
        else:
            raw_sid = w.register_schema(RAW_SCHEMA_NAME, "protobuf", mcapv2.raw_schema())
        ids = [
            w.register_channel(RAW_TOPIC, "protobuf", raw_sid),
            w.register_channel(EVENTS_TOPIC, "protobuf", w.register_schema(
                LOG_SCHEMA_NAME, "protobuf", mcapv2.log_schema())),
        ]
        for spec in self.specs:
            if self.batched:
                sid = w.register_schema(SIGNAL_BATCH_SCHEMA_PREFIX + spec.message, "protobuf",
                                        descriptor_set(sample_batch_file(spec)))
            else:
                sid = w.register_schema(spec.full_name, "protobuf",
                                        mcapv2.signal_schema(spec))
            ids.append(w.register_channel(signal_topic(spec.message), "protobuf", sid,
                                          mcapv2.units_metadata(spec)))
        return ids


def _frame_ref(msg: can.Message, t_ns: int, channel: str) -> Any:
    """The batched layout's raw 'payload': the frame itself, encoded with its window."""
    return (msg, channel)


class _SampleRef:
    """The batched layout's sample item: the sample itself, encoded with its window."""

    def __init__(self, specs: list[SignalSpec]) -> None:
        self._topics = {spec.message: SIGNALS + i for i, spec in enumerate(specs)}

    def item(self, s: DecodedSample) -> Item:
        return (self._topics[s.message], s.t_ns, s.rx_t_ns, s)  # type: ignore[return-value]

    def with_data(self, s: DecodedSample, data: bytes) -> Item:
        """The sample and its frame's payload: the values are decoded per window from it."""
        return (self._topics[s.message], s.t_ns, s.rx_t_ns, (s, data))  # type: ignore


_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish


class FastWriter(Writer):
    """mcap's :class:`Writer` whose :meth:`add_message` packs the message record with one
    ``struct`` call: the stock one builds a ``Message`` object and writes it field by field
    through ``RecordBuilder`` (~40 % of ``Recorder.on_frame``). The bookkeeping (statistics,
    chunk time range, message index) is the stock method's, on the same private objects, so
    the file is byte-identical (tests/daq/test_recording_layout.py); the mcap version is
    pinned in pyproject.toml for that reason."""

    def __init__(self, output: IO[bytes], **kw: Any) -> None:
        super().__init__(output, **kw)
        own = vars(self)
        self._stats: Any = own["_Writer__statistics"]
        self._chunk: Any = own["_Writer__chunk_builder"]
        self._chunk_bytes: int = own["_Writer__chunk_size"]

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        cb = self._chunk
        if cb is None:  # pragma: no cover - the recorder always chunks
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st = self._stats
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id,
                                                                  records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(_MESSAGE_RECORD.pack(0x05, 22 + len(data), channel_id, sequence, log_time,
                                       publish_time))
        buf.write(data)
        if buf.tell() > self._chunk_bytes:
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]


class _Syncer:
    """``fdatasync`` of a file on a thread of its own, so a slow disk never holds up the
    receive thread (which would let chunks grow and a kill -9 lose more); the error of a
    failed sync is raised by the next :meth:`request`."""

    def __init__(self, fd: int, path: Path) -> None:
        self._fd = fd
        self._path = path
        self._wake = threading.Event()
        self._stop = False
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name=f"fsync {path.name}",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stop:
                return
            try:
                os.fdatasync(self._fd)
            except OSError as exc:
                self.error = exc

    def request(self) -> None:
        if self.error is not None:
            exc, self.error = self.error, None
            raise exc
        self._wake.set()

    def close(self) -> None:
        """Stop the thread (safe twice); the caller syncs the finished file itself."""
        self._stop = True
        self._wake.set()
        self._thread.join()


class Sink:
    """One open MCAP file: channels in a fixed order, time-bounded chunks, file-level counts."""

    def __init__(
        self,
        path: Path,
        encoders: Encoders,
        dbc_text: str,
        test_meta: dict[str, str],
        config_json: bytes,
        chunk_interval_ns: int,
        compression: CompressionType,
        fh: IO[bytes],
        *,
        fsync: bool = True,
        batch_interval_ns: int = BATCH_INTERVAL_NS,
    ) -> None:
        self.path = path
        self._batcher: Batcher | None = None
        self._batch_ns = batch_interval_ns
        self.channel_ids: list[int] = []
        # created by daq.outputs.open_exclusive (O_EXCL + flock); owned by the sink from here
        self._fh = fh
        try:
            self._start(encoders, dbc_text, test_meta, config_json, compression)
        except OSError as exc:
            with contextlib.suppress(OSError):
                self._fh.close()
            raise RecordingError(f"{path}: cannot write recording: {exc.strerror}") from exc
        regular = stat.S_ISREG(os.fstat(fh.fileno()).st_mode)
        self._syncer = _Syncer(fh.fileno(), path) if fsync and regular else None
        self._interval = chunk_interval_ns
        self._next_flush = time.monotonic_ns() + chunk_interval_ns
        self.counts = [0] * len(self.channel_ids)
        self.dropped: dict[str, int] = {}
        #: counter kind (daq.codec.COUNTER_KINDS) -> message -> events in this file
        self.counters: dict[str, dict[str, int]] = {}
        self.kinds: dict[str, int] = {}
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.triggers: list[TriggerFire] = []
        self.closed = False

    def _start(self, encoders: Encoders, dbc_text: str, test_meta: dict[str, str],
               config_json: bytes, compression: CompressionType) -> None:
        """Header, schemas and channels (fixed order), attachments, test metadata."""
        self._writer = FastWriter(self._fh, chunk_size=8 * 1024 * 1024, compression=compression,
                                  index_types=INDEX_TYPES)
        w = self._writer
        w.start(profile=PROFILE, library=f"rigtwin {software_version()}")
        self.channel_ids = encoders.register(w)
        if encoders.batched:
            ids = self.channel_ids
            add = w.add_message
            self._batcher = Batcher(
                encoders.specs, RAW, SIGNALS,
                lambda topic, log_ns, data, pub_ns: add(ids[topic], log_ns, data, pub_ns, 0),
                self._batch_ns, encoders.decoders)
        now = time.time_ns()
        w.add_attachment(now, now, DBC_ATTACHMENT, "text/plain", dbc_text.encode())
        w.add_attachment(now, now, CONFIG_ATTACHMENT, "application/json", config_json)
        meta = dict(test_meta)
        if encoders.version != 1:  # version 1 files never said so: keep them as they were
            meta[FORMAT_KEY] = str(encoders.version)
            meta[LAYOUT_KEY] = encoders.layout
        w.add_metadata(TEST_METADATA, meta)
        w.flush()

    def write(self, item: Item) -> None:
        topic, log_ns, pub_ns, payload = item
        batcher = self._batcher
        if batcher is not None and topic != EVENTS:
            if topic == RAW:
                batcher.add_frame(payload[0], log_ns, payload[1])  # type: ignore[arg-type]
            elif isinstance(payload, tuple):
                batcher.add_sample(topic, payload[0], payload[1])
            else:
                batcher.add_sample(topic, payload)  # type: ignore[arg-type]
        else:
            # sequence 0 ("not assigned" in the MCAP spec): no reader uses it, and a running
            # number per message costs ~10 % of the compressed file
            self._writer.add_message(self.channel_ids[topic], log_ns, payload, pub_ns, 0)
        self.counts[topic] += 1
        if topic == RAW:
            if self.first_ns is None:
                self.first_ns = log_ns
            self.last_ns = log_ns

    def note_event(self, ev: CodecEvent) -> None:
        self.kinds[ev.kind] = self.kinds.get(ev.kind, 0) + 1
        lost = ev.data.get("dropped") if ev.kind == "gap" else None
        if isinstance(lost, int) and lost > 0:
            self.dropped[ev.source] = self.dropped.get(ev.source, 0) + lost
        ck = counter_kind(ev.kind, ev.data)
        if ck is not None and ck != "dropped":
            by = self.counters.setdefault(ck, {})
            by[ev.source] = by.get(ev.source, 0) + 1

    def maybe_flush(self) -> None:
        """Close the open chunk and hand it to the OS once it is ``interval`` old."""
        now = time.monotonic_ns()
        if now >= self._next_flush:
            try:
                if self._batcher is not None:  # the chunk holds whole windows
                    self._batcher.flush()
                self._writer.flush()
                if self._syncer is not None:
                    # to the disk, not just the page cache: a power cut then loses at most
                    # the open chunk too (measured: docs/daq.md)
                    self._syncer.request()
            except OSError as exc:  # disk full, file system gone: say which file
                raise RecordingError(f"{self.path}: write failed: {exc.strerror}") from exc
            self._next_flush = now + self._interval

    def close(self, summary: dict[str, str]) -> int:
        """Write the summary metadata, the index and close the file; returns the file size."""
        if self.closed:
            return self.path.stat().st_size if self.path.exists() else 0
        self.closed = True
        try:
            if self._syncer is not None:
                self._syncer.close()
            if self._batcher is not None:
                self._batcher.flush()
            self._writer.add_metadata(SUMMARY_METADATA, summary)
            self._writer.finish()
            if self._syncer is not None:
                os.fdatasync(self._fh.fileno())
            self._fh.close()
        except OSError as exc:
            with contextlib.suppress(OSError):
                self._fh.close()
            raise RecordingError(f"{self.path}: cannot finish recording: {exc.strerror}; "
                                 f"'rigtwin recover' rebuilds its complete chunks") from exc
        return self.path.stat().st_size
