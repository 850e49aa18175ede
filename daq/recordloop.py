"""The receive loop of a recording: bus -> :class:`daq.recorder.Recorder` until a stop.

Stopping (duration, a ``stop`` event, SIGINT/SIGTERM/SIGHUP) keeps everything that arrived
before the stop: the frames still queued in the bus are drained into the file first.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import TYPE_CHECKING, Any

import can

from daq.errors import BusError

if TYPE_CHECKING:
    from daq.recorder import Recorder, RecordingSummary

#: signals that stop a recording cleanly (SIGHUP: the ssh connection or terminal went away)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def record_bus(
    bus: Any,
    recorder: Recorder,
    *,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    handle_signals: bool = True,
    progress: Callable[[Recorder, float], None] | None = None,
    progress_interval_s: float = 1.0,
    poll_s: float = 0.05,
    drain_max_s: float = 10.0,
    keep_untriggered: bool = False,
) -> RecordingSummary:
    """Receive from ``bus`` into ``recorder`` until duration, ``stop``, SIGINT/SIGTERM/SIGHUP,
    or the trigger's last window; then close the recorder and return its summary.

    Stopping keeps everything that arrived before the stop: the frames still queued in the
    bus (socket buffer, python-can's queue) are drained into the file up to the first frame
    stamped after the stop instant, or until the queue is empty (at most ``drain_max_s`` of
    work, noted in the file if cut short). The count is in the summary and a ``note`` event.

    ``keep_untriggered``: when a ``single``-mode trigger has not fired by the end, write the
    pre-trigger buffer anyway (:meth:`Recorder.keep_pretrigger`) instead of no file.

    ``bus`` is a :class:`daq.bus.RigBus` (bus down/up and rx overflows are recorded) or any
    ``can.BusABC``. Signal handlers are installed only in the main thread.
    """
    stop_event = stop or threading.Event()
    stop_at: list[int] = []  # wall-clock instant of a stop signal, ns
    old: dict[signal.Signals, Any] = {}
    if handle_signals and threading.current_thread() is threading.main_thread():
        def _handler(signum: int, frame: FrameType | None) -> None:
            if not stop_at:
                stop_at.append(time.time_ns())
            stop_event.set()
        for sig in STOP_SIGNALS:
            old[sig] = signal.signal(sig, _handler)
    t0 = time.monotonic()
    next_progress = t0 + progress_interval_s
    recv = bus.recv
    poll_events = getattr(bus, "poll_events", None)
    try:
        while not stop_event.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            try:
                msg = recv(poll_s)
            except can.CanError as exc:
                raise BusError(f"bus {getattr(bus, 'channel_info', '')}: {exc}") from exc
            if msg is not None:
                recorder.on_frame(msg)
                # drain what is already queued without re-checking the clock each frame
                for _ in range(256):
                    msg = recv(0.0)
                    if msg is None:
                        break
                    recorder.on_frame(msg)
            else:
                recorder.tick()
            if poll_events is not None:
                _poll(bus, recorder, poll_events)
            if recorder.finished:
                break
            if progress is not None and now >= next_progress:
                progress(recorder, now - t0)
                next_progress = now + progress_interval_s
        if not recorder.finished:
            _drain(bus, recorder, stop_at[0] if stop_at else time.time_ns(), drain_max_s)
        if keep_untriggered and not recorder.trigger_times_ns:
            recorder.keep_pretrigger("stopped" if stop_event.is_set() else "ended")
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return recorder.close()


def _poll(bus: Any, recorder: Recorder, poll_events: Callable[[], Any]) -> None:
    for ev in poll_events():
        recorder.mark(ev.kind, t_ns=ev.t_ns, source=ev.source, detail=ev.detail, data=ev.data)
    recorder.set_rx_overflows(getattr(bus, "rx_overflows", None))


def _drain(bus: Any, recorder: Recorder, stop_ns: int, max_s: float) -> None:
    """Write the frames that arrived before ``stop_ns`` and are still queued."""
    t0 = time.monotonic()
    n = 0
    cut = False
    while True:
        try:
            msg = bus.recv(0.0)
        except can.CanError:
            break  # the bus went away while stopping: keep what was written
        if msg is None:
            break
        recorder.on_frame(msg)
        n += 1
        t_ns = getattr(msg, "t_ns", None)
        if t_ns is None:
            t_ns = int(msg.timestamp * 1e9 + 0.5)
        if t_ns > stop_ns or recorder.finished:
            break
        if n % 1024 == 0 and time.monotonic() - t0 > max_s:
            cut = True
            break
    poll_events = getattr(bus, "poll_events", None)
    if poll_events is not None:
        _poll(bus, recorder, poll_events)
    recorder.note_drained(n, time.monotonic() - t0, cut)


def print_progress(recorder: Recorder, elapsed_s: float) -> None:
    """A one-line progress report on stderr (overwritten in place on a terminal)."""
    stats = recorder.codec.stats()
    end = "\r" if sys.stderr.isatty() else "\n"
    sys.stderr.write(f"{elapsed_s:8.1f} s  {recorder.frames} frames  "
                     f"{stats.dropped_total} dropped  {stats.unknown_total} unknown{end}")
    sys.stderr.flush()
