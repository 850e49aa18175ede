"""Writing one MCAP recording file: channels in a fixed order, JSON encoders, timed chunks.

Private to :mod:`daq.recorder`, which decides what goes into which file.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import threading
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO

import can
from mcap.writer import CompressionType, Writer

from daq.codec import Codec, CodecEvent, DecodedSample, counter_kind
from daq.errors import RecordingError
from daq.schema import (
    CONFIG_ATTACHMENT,
    DBC_ATTACHMENT,
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    EVENTS_TOPIC,
    RAW_SCHEMA,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    SUMMARY_METADATA,
    TEST_METADATA,
    signal_schema,
    signal_topic,
)
from daq.trigger import TriggerFire

PROFILE = "rigtwin"
RAW = 0  # topic index of /can/raw in every sink
EVENTS = 1  # topic index of /events
SIGNALS = 2  # topic index of the first /signals/<MESSAGE>
_B = ("false", "true")


def software_version() -> str:
    """The installed distribution's version, as ``rigtwin.__version__`` reads it (daq imports no
    rigtwin module)."""
    try:
        return version("rigtwin")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "0.0.0+unknown"


# an item waiting for a sink: (topic index, log_time, publish_time, payload)
Item = tuple[int, int, int, bytes]


_CHANNEL_JSON: dict[str, str] = {}


def raw_frame_json(msg: can.Message, t_ns: int, channel: str) -> bytes:
    """Encode a frame as ``rigtwin.CanDataFrame`` JSON; same content as ``RawFrame.to_json``.

    Hand-formatted: about twice as fast as ``json.dumps`` on a dict, and this runs per frame.
    """
    chan = _CHANNEL_JSON.get(channel)
    if chan is None:
        chan = _CHANNEL_JSON[channel] = json.dumps(channel)
    data = msg.data
    n = len(data)
    dlc = can.util.len2dlc(n) if msg.is_fd else (msg.dlc if msg.dlc is not None else n)
    return (
        f'{{"timestamp_ns":{t_ns},"BusChannel":{chan},"ID":{msg.arbitration_id},'
        f'"IDE":{_B[msg.is_extended_id]},"DLC":{dlc},"DataLength":{n},'
        f'"DataBytes":[{",".join(map(str, data))}],"Dir":"{"Rx" if msg.is_rx else "Tx"}",'
        f'"EDL":{_B[msg.is_fd]},"BRS":{_B[msg.bitrate_switch]},'
        f'"ESI":{_B[msg.error_state_indicator]},"RTR":{_B[msg.is_remote_frame]},'
        f'"ErrorFrame":{_B[msg.is_error_frame]}}}'
    ).encode()


class SampleEncoder:
    """JSON of one decoded-signal message with a %-template per DBC message.

    Valid JSON as long as every value is finite, which holds for integer-coded signals; a
    message with IEEE float signals is encoded with ``json.dumps`` instead.
    """

    def __init__(self, codec: Codec, first_topic: int) -> None:
        self._by_name: dict[str, tuple[int, str | None, tuple[str, ...]]] = {}
        for i, (name, info) in enumerate(codec.messages.items()):
            sigs = tuple(s for s in info.units if s != info.counter_signal)
            msg = codec.db.get_message_by_name(name)
            plain = not any(s.is_float for s in msg.signals)
            tmpl = ('{"timestamp_ns":%d,"rx_timestamp_ns":%d,"counter":%d'
                    + "".join(f',"{s}":%r' for s in sigs) + "}") if plain else None
            self._by_name[name] = (first_topic + i, tmpl, sigs)

    def topic(self, message: str) -> int:
        return self._by_name[message][0]

    def encode(self, s: DecodedSample) -> Item:
        topic, tmpl, sigs = self._by_name[s.message]
        v = s.values
        if tmpl is not None and s.counter is not None:
            payload = (tmpl % (s.t_ns, s.rx_t_ns, s.counter, *[v[k] for k in sigs])).encode()
        else:
            payload = json.dumps(
                {"timestamp_ns": s.t_ns, "rx_timestamp_ns": s.rx_t_ns, "counter": s.counter,
                 **v},
                separators=(",", ":"),
            ).encode()
        return (topic, s.t_ns, s.rx_t_ns, payload)


def event_json(ev: CodecEvent) -> bytes:
    return json.dumps(
        {"timestamp_ns": ev.t_ns, "kind": ev.kind, "source": ev.source, "detail": ev.detail,
         "data": ev.data},
        separators=(",", ":"),
    ).encode()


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
        codec: Codec,
        dbc_text: str,
        test_meta: dict[str, str],
        config_json: bytes,
        chunk_interval_ns: int,
        compression: CompressionType,
        fh: IO[bytes],
        *,
        fsync: bool = True,
    ) -> None:
        self.path = path
        self.channel_ids: list[int] = []
        # created by daq.outputs.open_exclusive (O_EXCL + flock); owned by the sink from here
        self._fh = fh
        try:
            self._start(codec, dbc_text, test_meta, config_json, compression)
        except OSError as exc:
            with contextlib.suppress(OSError):
                self._fh.close()
            raise RecordingError(f"{path}: cannot write recording: {exc.strerror}") from exc
        regular = stat.S_ISREG(os.fstat(fh.fileno()).st_mode)
        self._syncer = _Syncer(fh.fileno(), path) if fsync and regular else None
        self._seq = [0] * len(self.channel_ids)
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

    def _start(self, codec: Codec, dbc_text: str, test_meta: dict[str, str],
               config_json: bytes, compression: CompressionType) -> None:
        """Header, schemas and channels (fixed order), attachments, test metadata."""
        self._writer = Writer(self._fh, chunk_size=8 * 1024 * 1024, compression=compression)
        w = self._writer
        w.start(profile=PROFILE, library=f"rigtwin {software_version()}")
        raw_sid = w.register_schema(RAW_SCHEMA_NAME, "jsonschema",
                                    json.dumps(RAW_SCHEMA).encode())
        ev_sid = w.register_schema(EVENT_SCHEMA_NAME, "jsonschema",
                                   json.dumps(EVENT_SCHEMA).encode())
        self.channel_ids = [
            w.register_channel(RAW_TOPIC, "json", raw_sid),
            w.register_channel(EVENTS_TOPIC, "json", ev_sid),
        ]
        for info in codec.messages.values():
            schema = signal_schema(info.name, info.units)
            sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            self.channel_ids.append(w.register_channel(signal_topic(info.name), "json", sid))
        now = time.time_ns()
        w.add_attachment(now, now, DBC_ATTACHMENT, "text/plain", dbc_text.encode())
        w.add_attachment(now, now, CONFIG_ATTACHMENT, "application/json", config_json)
        w.add_metadata(TEST_METADATA, test_meta)
        w.flush()

    def write(self, item: Item) -> None:
        topic, log_ns, pub_ns, payload = item
        seq = self._seq[topic] = self._seq[topic] + 1
        self._writer.add_message(self.channel_ids[topic], log_ns, payload, pub_ns, seq)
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
