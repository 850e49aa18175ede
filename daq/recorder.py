"""Record CAN frames to MCAP: raw frames, decoded signals, events, DBC and test configuration.

Layout as in :mod:`daq.schema`. Chunks are closed by time (``chunk_interval_s``, default 0.5 s)
rather than only by size, so a crash (kill -9, power loss) loses at most that much; the
complete chunks of a truncated file are rebuilt by ``rigtwin recover``.

With a trigger in ``single`` mode nothing is written until it fires: a ring buffer holds the
pre-trigger time, and each trigger produces its own file (the first at ``path``, then
``<stem>-002.mcap`` ...). In ``continuous`` mode everything is written and each trigger is
marked by an event. The recorder is not thread-safe: call it from the thread that reads the bus.

Listeners (``Recorder(..., listeners=[fn])`` or :meth:`Recorder.add_listener`) see the stream as
it is received: every :class:`~daq.codec.DecodedSample` and every event (codec gaps, release,
trigger, start/stop, bus events), whether or not a triggered file is open yet. They run on the
receive thread, so they must be cheap (hand the item to a queue); an exception in one is counted
and noted once in the recording, never lost frames.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import can
from mcap.writer import CompressionType

from daq.codec import Codec, CodecEvent, DecodedSample
from daq.errors import ConfigError, OutputError, RecordingError
from daq.mcapbatch import BATCH_INTERVAL_NS
from daq.mcapwrite import (
    EVENTS,
    RAW,
    Encoders,
    Item,
    Sink,
    raw_frame_json,
    software_version,
)
from daq.outputs import check_output, open_exclusive
from daq.recordsummary import RecordingSummary, TestMetadata
from daq.schema import DEFAULT_DBC, DEFAULT_LAYOUT, EVENT_SCHEMA, FORMAT_VERSION
from daq.trigger import (
    Detection,
    PreTriggerRing,
    ReleaseDetector,
    TriggerConfig,
    TriggerController,
    TriggerFire,
)

_EVENT_KINDS: tuple[str, ...] = tuple(EVENT_SCHEMA["properties"]["kind"]["enum"])

#: A receive-path listener: called with each decoded sample and each event, in receive order.
Listener = Callable[[DecodedSample | CodecEvent], None]

__all__ = [
    "STOP_SIGNALS",
    "Listener",
    "Recorder",
    "RecordingSummary",
    "TestMetadata",
    "print_progress",
    "raw_frame_json",
    "record_bus",
]


class Recorder:
    """Record frames to MCAP; a context manager whose ``close()`` is safe twice.

    Parameters
    ----------
    path : output file (with a ``single``-mode trigger: the first triggered file).
    dbc : DBC file decoding the frames.
    metadata : test id, experiment, masses, operator (``TestMetadata`` or a mapping of the
        same field names).
    trigger : ``None`` records everything; else a :class:`TriggerConfig`.
    sample_rates_hz : node-rate override per message name (see :class:`daq.codec.Codec`).
    channel : bus channel name stored in each raw frame when the frame carries none.
    config : extra test configuration merged into the ``test-config.json`` attachment.
    chunk_interval_s : the longest time a chunk stays open (bounds crash loss).
    listeners : called on the receive thread with each DecodedSample (before the release or
        trigger events it causes) and each CodecEvent; see :meth:`add_listener`.
    force : replace existing files (never one being written by another process).
    fsync : ``fdatasync`` each closed chunk, so a power cut loses at most one chunk interval.
    start_ns : time of the ``start`` event (default: now); an import passes its first frame's.
    extra_metadata : more ``rigtwin.test`` metadata fields (an import: the source file, hash).
    format_version : 2 (protobuf, the default) or 1 (the old JSON, for comparisons).
    layout : format 2's ``per-sample`` (one MCAP message per frame and per sample, the
        default) or ``batched`` (one per 50 ms window and topic: smaller, cheaper to write;
        :mod:`daq.proto.batch`).
    batch_interval_s : the batched layout's window (receive time), at most the chunk interval.

    Every name the recorder will write is checked here, before anything is armed (directory
    writable, name free unless ``force``): a ``single``-mode trigger then holds the next
    file's name claimed (an empty file, ``O_EXCL``) while armed, and removes it if it never
    fires.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        dbc: str | Path = DEFAULT_DBC,
        metadata: TestMetadata | Mapping[str, Any] | None = None,
        trigger: TriggerConfig | None = None,
        sample_rates_hz: Mapping[str, float] | None = None,
        channel: str = "",
        config: Mapping[str, Any] | None = None,
        chunk_interval_s: float = 0.5,
        compression: str = "zstd",
        listeners: Sequence[Listener] = (),
        force: bool = False,
        fsync: bool = True,
        start_ns: int | None = None,
        extra_metadata: Mapping[str, str] | None = None,
        format_version: int = FORMAT_VERSION,
        layout: str = DEFAULT_LAYOUT,
        batch_interval_s: float = BATCH_INTERVAL_NS / 1e9,
    ) -> None:
        if not 0 < chunk_interval_s <= 1.0:
            raise ConfigError(f"chunk interval must be in (0, 1] s, got {chunk_interval_s}")
        if not 0 < batch_interval_s <= chunk_interval_s:
            raise ConfigError(f"batch interval must be in (0, {chunk_interval_s}] s (the chunk "
                              f"interval), got {batch_interval_s}")
        self._batch_ns = round(batch_interval_s * 1e9)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise ConfigError(f"compression {compression!r}: expected zstd, lz4 or none")
        self.path = Path(path)
        self._force = force
        self._fsync = fsync
        self._check_names(trigger)
        self.codec = Codec(dbc, sample_rates_hz=sample_rates_hz)
        self.trigger = trigger
        self.channel = channel
        if isinstance(metadata, TestMetadata) or metadata is None:
            meta = metadata or TestMetadata()
        else:
            try:
                meta = TestMetadata(**dict(metadata))
            except TypeError as exc:
                raise ConfigError(f"test metadata: {exc}") from exc
        self.metadata = meta
        self._test_meta = {
            **meta.to_strings(),
            "software_version": software_version(),
            "dbc_file": self.codec.dbc_path.name,
            "sample_rates_hz": json.dumps(
                {n: i.sample_rate_hz for n, i in self.codec.messages.items()}),
            "trigger": json.dumps(asdict(trigger)) if trigger else "",
            **dict(extra_metadata or {}),
        }
        self._config_json = json.dumps(
            {
                "test": asdict(meta),
                "trigger": asdict(trigger) if trigger else None,
                "sample_rates_hz": {n: i.sample_rate_hz for n, i in self.codec.messages.items()},
                "dbc_file": str(self.codec.dbc_path),
                "software_version": software_version(),
                **dict(config or {}),
            },
            indent=2,
            default=str,
        ).encode()
        try:
            self._dbc_text = self.codec.dbc_path.read_text()
        except OSError as exc:  # pragma: no cover - the codec just read it
            raise RecordingError(f"{self.codec.dbc_path}: {exc.strerror}") from exc
        self._chunk_ns = round(chunk_interval_s * 1e9)
        self._compression = comp
        self._enc = Encoders(self.codec, format_version, layout)
        self._encode_raw = self._enc.raw
        self._with_data = self._enc.sample_with_data
        if self._with_data is not None:
            # batched: values are decoded per window (daq.batchcodec), so at receive time
            # only the counter is read, except where the receive path itself needs values
            # (the release detector's status message, an accel trigger; any listener)
            cfg = trigger or TriggerConfig()
            watched = {cfg.status_message} | ({cfg.accel_message} if trigger else set())
            self.codec.decode_lazily(n for n in self.codec.messages if n not in watched)
        self._detector = ReleaseDetector(trigger or TriggerConfig())
        self._controller = TriggerController(trigger) if trigger else None
        single = trigger is not None and trigger.mode == "single"
        self._ring: PreTriggerRing[tuple[Item, CodecEvent | None]] | None = (
            PreTriggerRing(trigger.pre_ns) if single and trigger is not None else None
        )
        self._sink: Sink | None = None
        # pre-trigger items still to be written after a trigger: a few per received frame, so
        # that the receive thread (and its listeners) are not held up by writing ~1 s of data
        self._backlog: deque[tuple[Item, CodecEvent | None]] = deque()
        self._closed_paths: list[Path] = []
        # single mode: the next triggered file's name, claimed while armed
        self._claim: tuple[Path, IO[bytes]] | None = None
        self._size = 0
        self._written = 0
        self._frames = 0
        self._decoded = 0
        self._bus_errors = 0
        self._bus_down = 0
        self._rx_overflows: int | None = None
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._summary: RecordingSummary | None = None
        self._last_status: dict[str, float] = {}
        self._drained = 0
        self._listeners: list[Listener] = list(listeners)
        self._listener_failed: set[int] = set()
        self.listener_errors = 0
        if self._ring is None:
            self._sink = self._open_sink(self.path)
            self._emit(CodecEvent(time.time_ns() if start_ns is None else start_ns, "start",
                                  "recorder", "recording started"))
        else:
            self._claim_next()

    # ----------------------------------------------------------------- context manager
    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ----------------------------------------------------------------- sinks
    def _check_names(self, trigger: TriggerConfig | None) -> None:
        """Every file this recorder may write can be created (before arming; no side effect)."""
        check_output(self.path, force=self._force, what="recording")
        if trigger is None or trigger.mode != "single" or self._force:
            return
        if trigger.max_triggers is not None:
            for n in range(1, trigger.max_triggers):
                check_output(self._numbered(n), what="recording")
            return
        # unbounded: no name of the pattern may be taken
        pat = re.compile(rf"{re.escape(self.path.stem)}-\d{{3,}}{re.escape(self.path.suffix)}")
        taken = sorted(q.name for q in self.path.parent.iterdir() if pat.fullmatch(q.name))
        if taken:
            raise OutputError(
                f"{self.path.parent / taken[0]}: recording already exists ({len(taken)} "
                f"file(s) named {self.path.stem}-NNN{self.path.suffix}, which later triggers "
                "write); --force replaces them")

    def _numbered(self, n: int) -> Path:
        """The name of triggered file ``n`` (0-based): OUT, OUT-002, OUT-003, ..."""
        if n == 0:
            return self.path
        return self.path.with_name(f"{self.path.stem}-{n + 1:03d}{self.path.suffix}")

    def _open_sink(self, path: Path, fh: IO[bytes] | None = None) -> Sink:
        if fh is None:
            fh = open_exclusive(path, force=self._force, what="recording")
        try:
            return Sink(path, self._enc, self._dbc_text, self._test_meta, self._config_json,
                        self._chunk_ns, self._compression, fh, fsync=self._fsync,
                        batch_interval_ns=self._batch_ns)
        except BaseException:
            fh.close()
            raise

    def _next_path(self) -> Path:
        return self._numbered(len(self._closed_paths) + (self._sink is not None))

    def _claim_next(self) -> None:
        """Hold the next triggered file's name while armed: a second recorder to the same
        name fails now, not when the trigger fires and the test is lost."""
        path = self._next_path()
        self._claim = (path, open_exclusive(path, force=self._force, what="recording"))

    def _release_claim(self) -> None:
        """The trigger never fired: remove the empty claimed file (if it is still ours)."""
        claim, self._claim = self._claim, None
        if claim is None:
            return
        path, fh = claim
        with contextlib.suppress(OSError):
            st = os.fstat(fh.fileno())
            now = os.stat(path)
            if (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino) and st.st_size == 0:
                path.unlink()
        fh.close()

    def keep_pretrigger(self, reason: str) -> None:
        """Write what the pre-trigger buffer holds now (a test stopped before its trigger,
        e.g. ``rigtwin emulate --record`` interrupted), marked by a ``note`` event."""
        if self._ring is None or self._sink is not None or not len(self._ring):
            return
        assert self._claim is not None
        path, fh = self._claim
        self._claim = None
        sink = self._sink = self._open_sink(path, fh)
        oldest = self._ring.oldest_ns() or time.time_ns()
        self._emit_to(sink, CodecEvent(oldest, "start", "recorder", "untriggered buffer"))
        self._backlog.extend(self._ring.drain(oldest))
        self._emit(CodecEvent(time.time_ns(), "note", "recorder",
                              f"stopped before the trigger fired ({reason}); the pre-trigger "
                              "buffer is kept"))

    def _file_summary(self, sink: Sink) -> dict[str, str]:
        stats = self.codec.stats()
        fires = sink.triggers
        out = {
            "frames": str(sink.counts[RAW]),
            "events": str(sink.counts[EVENTS]),
            "dropped_total": str(sum(sink.dropped.values())),
            "dropped": json.dumps({n: sink.dropped.get(n, 0) for n in self.codec.messages}),
            # duplicated / reordered / counter_resets / time_gaps events, per message
            "counters": json.dumps(sink.counters),
            "unknown_frames": str(stats.unknown_total),
            "bad_length_frames": str(stats.bad_length_total),
            "event_counts": json.dumps(sink.kinds),
            "rx_overflows": "not available" if self._rx_overflows is None
            else str(self._rx_overflows),
            "start_ns": "" if sink.first_ns is None else str(sink.first_ns),
            "end_ns": "" if sink.last_ns is None else str(sink.last_ns),
            "duration_s": "0" if sink.first_ns is None or sink.last_ns is None
            else f"{(sink.last_ns - sink.first_ns) / 1e9:.9f}",
            "trigger_time_ns": str(fires[0].t_ns) if fires else "",
            "trigger_times_ns": json.dumps([f.t_ns for f in fires]),
            "trigger_source": fires[0].detection.kind if fires else "",
            "trigger_signal": fires[0].detection.signal if fires else "",
            "pre_trigger_s": "" if not fires or sink.first_ns is None
            else f"{(fires[0].t_ns - sink.first_ns) / 1e9:.9f}",
            "rates_hz": json.dumps(stats.rates_hz),
            # what the rig controller last reported (test id, masses, magnets) as a cross-check
            "rig_status": json.dumps(self._last_status),
            "recovered": "false",
        }
        return out

    def _close_sink(self) -> None:
        sink = self._sink
        if sink is None:
            return
        self._sink = None
        self._write_backlog(sink, len(self._backlog))
        self._emit_to(sink, CodecEvent(sink.last_ns or time.time_ns(), "stop", "recorder",
                                       "recording stopped"))
        self._size += sink.close(self._file_summary(sink))
        self._written += sink.counts[RAW]
        self._closed_paths.append(sink.path)

    # ----------------------------------------------------------------- listeners
    def add_listener(self, listener: Listener) -> None:
        """Call ``listener(item)`` with every later DecodedSample and CodecEvent.

        It runs on the receive thread: keep it to a few microseconds (e.g. ``queue.put``). An
        exception it raises is swallowed and counted in :attr:`listener_errors`; the first one
        of each listener is recorded as a ``note`` event.
        """
        self._listeners.append(listener)

    def remove_listener(self, listener: Listener) -> None:
        """Stop calling ``listener`` (no error if it was not added)."""
        if listener in self._listeners:
            self._listeners.remove(listener)

    def _notify(self, item: DecodedSample | CodecEvent) -> None:
        for fn in self._listeners:
            try:
                fn(item)
            except Exception as exc:  # a consumer's bug must not cost recorded frames
                self.listener_errors += 1
                if id(fn) not in self._listener_failed:
                    self._listener_failed.add(id(fn))
                    name = getattr(fn, "__qualname__", type(fn).__name__)
                    self._emit(CodecEvent(time.time_ns(), "note", "recorder",
                                          f"listener {name} failed: {exc!r}"))

    # ----------------------------------------------------------------- writing
    def _write_backlog(self, sink: Sink, n: int) -> None:
        backlog = self._backlog
        for _ in range(min(n, len(backlog))):
            item, ev = backlog.popleft()
            sink.write(item)
            if ev is not None:
                sink.note_event(ev)

    def _emit_to(self, sink: Sink, ev: CodecEvent) -> None:
        sink.write((EVENTS, ev.t_ns, ev.t_ns, self._enc.event(ev)))
        sink.note_event(ev)
        if self._listeners:
            self._notify(ev)

    def _emit(self, ev: CodecEvent) -> None:
        if self._listeners:
            self._notify(ev)
        item: Item = (EVENTS, ev.t_ns, ev.t_ns, self._enc.event(ev))
        if self._backlog:
            self._backlog.append((item, ev))
        elif self._sink is not None:
            self._sink.write(item)
            self._sink.note_event(ev)
        elif self._ring is not None:
            self._ring.append(ev.t_ns, (item, ev))

    def _put(self, item: Item, rx_ns: int) -> None:
        if self._backlog:
            self._backlog.append((item, None))
        elif self._sink is not None:
            self._sink.write(item)
        elif self._ring is not None:
            self._ring.append(rx_ns, (item, None))

    def mark(self, kind: str, *, t_ns: int | None = None, source: str = "", detail: str = "",
             data: Mapping[str, Any] | None = None) -> None:
        """Record an event from outside the codec (bus_down, bus_up, rx_overflow, note)."""
        self._check_open()
        if kind not in _EVENT_KINDS:
            raise ConfigError(f"event kind {kind!r}: expected one of {', '.join(_EVENT_KINDS)}")
        t = time.time_ns() if t_ns is None else t_ns
        if kind == "bus_down":
            self._bus_down += 1
        self._emit(CodecEvent(t, kind, source, detail, dict(data or {})))

    def set_rx_overflows(self, total: int | None) -> None:
        """Total kernel receive-queue drops so far (``None``: not available on this bus)."""
        self._rx_overflows = total

    def _check_open(self) -> None:
        if self._summary is not None:
            raise RecordingError(f"{self.path}: recorder already closed")

    def on_frame(self, msg: can.Message) -> None:
        """Record one received frame: raw always, decoded when the DBC knows it."""
        if self._summary is not None:
            raise RecordingError(f"{self.path}: recorder already closed")
        t_ns = getattr(msg, "t_ns", None)  # exact kernel time from daq.bus.RxMessage
        if t_ns is None:
            t_ns = int(msg.timestamp * 1e9 + 0.5)
        self._frames += 1
        if self._first_ns is None:
            self._first_ns = t_ns
        self._last_ns = t_ns
        ctrl = self._controller
        if ctrl is not None and ctrl.active is not None:
            done = ctrl.window_done(t_ns)
            if done is not None and self._ring is not None:
                self._close_sink()
                if not ctrl.finished:
                    self._claim_next()
        chan = str(msg.channel) if msg.channel else self.channel
        self._put((RAW, t_ns, t_ns, self._encode_raw(msg, t_ns, chan)), t_ns)
        if msg.is_error_frame:
            self._bus_errors += 1
            self._emit(CodecEvent(t_ns, "bus_error", f"0x{msg.arbitration_id:X}",
                                  "error frame", {"id": msg.arbitration_id,
                                                  "data": list(msg.data)}))
        elif not msg.is_remote_frame:
            data = bytes(msg.data)
            with_data = self._with_data
            sample, events = self.codec.decode(msg.arbitration_id, data, t_ns,
                                               msg.is_extended_id,
                                               with_data is None or bool(self._listeners))
            for ev in events:
                self._emit(ev)
            if sample is not None:
                self._decoded += 1
                self._put(self._enc.sample(sample) if with_data is None
                          else with_data(sample, data), t_ns)
                if self._listeners:
                    self._notify(sample)
                self._on_sample(sample)
        sink = self._sink
        if sink is not None:
            if self._backlog:
                self._write_backlog(sink, 4)
            sink.maybe_flush()

    def _on_sample(self, sample: DecodedSample) -> None:
        if sample.message == self._detector.config.status_message:
            self._last_status = sample.values
        ctrl = self._controller
        if ctrl is None:
            dets, fire = self._detector.feed(sample), None
        else:
            dets, fire = ctrl.feed(sample)
        for det in dets:
            if det.kind == "release":
                self._emit(CodecEvent(det.t_ns, "release", f"{sample.message}.{det.signal}",
                                      f"{det.signal} released", {"signal": det.signal}))
        if fire is not None:
            self._fire(fire, sample.message)

    def _fire(self, fire: TriggerFire, message: str) -> None:
        assert self.trigger is not None
        det: Detection = fire.detection
        if self._ring is not None:
            claim, self._claim = self._claim, None
            path, fh = claim if claim is not None else (self._next_path(), None)
            sink = self._sink = self._open_sink(path, fh)
            self._emit_to(sink, CodecEvent(fire.window_start_ns, "start", "recorder",
                                           f"triggered file {fire.index + 1}"))
            self._backlog.extend(self._ring.drain(fire.window_start_ns - self._ring.margin_ns))
        assert self._sink is not None
        self._sink.triggers.append(fire)
        self._emit(CodecEvent(
            fire.t_ns, "trigger", f"{message}.{det.signal}",
            f"trigger {fire.index + 1} on {det.kind} ({det.signal} = {det.value:g})",
            {"index": fire.index, "t_ns": fire.t_ns, "source": det.kind, "signal": det.signal,
             "value": det.value, "pre_s": self.trigger.pre_s, "post_s": self.trigger.post_s,
             "mode": self.trigger.mode},
        ))

    def note_drained(self, frames: int, took_s: float, cut: bool) -> None:
        """Record what the stop drained from the bus queue (see :func:`record_bus`)."""
        self._drained += frames
        if frames or cut:
            more = "; cut short, more may have been queued" if cut else ""
            self.mark("note", source="recorder",
                      detail=f"stop: {frames} queued frames written in {took_s:.3f} s{more}",
                      data={"drained_frames": frames, "drain_s": took_s, "cut": cut})

    def tick(self) -> None:
        """Call when the bus is idle: closes a due chunk so idle time loses nothing."""
        if self._sink is not None:
            self._write_backlog(self._sink, len(self._backlog))
            self._sink.maybe_flush()

    # ----------------------------------------------------------------- state
    @property
    def finished(self) -> bool:
        """A trigger with ``max_triggers`` has completed all its windows."""
        return self._controller is not None and self._controller.finished

    @property
    def trigger_times_ns(self) -> tuple[int, ...]:
        return tuple(f.t_ns for f in self._controller.fires) if self._controller else ()

    @property
    def frames(self) -> int:
        return self._frames

    def close(self) -> RecordingSummary:
        """Finish the file(s) and return the summary; safe to call again."""
        if self._summary is not None:
            return self._summary
        try:
            for ev in self.codec.finish():  # a step back on the last frame
                self._emit(ev)
            self._close_sink()
        finally:
            self._release_claim()
            stats = self.codec.stats()
            self._summary = RecordingSummary(
                paths=tuple(self._closed_paths),
                frames=self._frames,
                frames_written=self._written,
                decoded=self._decoded,
                dropped=stats.dropped,
                unknown_frames=stats.unknown_total,
                bad_length_frames=stats.bad_length_total,
                bus_errors=self._bus_errors,
                rx_overflows=self._rx_overflows,
                bus_down_count=self._bus_down,
                trigger_times_ns=self.trigger_times_ns,
                start_ns=self._first_ns,
                end_ns=self._last_ns,
                file_size_bytes=self._size,
                stop_drained_frames=self._drained,
                counters=stats.counters,
            )
        return self._summary


# the receive loop lives in daq.recordloop (kept apart for size); imported here for callers
from daq.recordloop import STOP_SIGNALS, print_progress, record_bus  # noqa: E402
