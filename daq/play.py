"""Play a recording's raw frames (MCAP or any CAN log python-can reads) onto any python-can bus
with the original timing.

Like ``canplayer`` and ``ros2 bag play``: ``rate`` factor, ``loop``, ``start_offset_s``,
``duration_s`` and an id filter. Scheduling is absolute: frame k is due at
``t_start + (t_k - t_0) / rate`` on ``perf_counter``, so sleep overshoot never accumulates. The
player sleeps until ``spin_s`` (0.2 ms) before a frame is due and busy-waits the rest. A frame
that is already late is sent at once (a burst catches up; nothing is skipped). The garbage
collector is paused while playing, and ``realtime`` plays from a SCHED_FIFO thread.

The timing error of every frame (actual send time − scheduled, measured just before
``bus.send``) is summarised in the returned :class:`PlayReport`.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Generator, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from daq.canfilter import CanFilters
from daq.errors import BusError, ConfigError
from daq.readers import open_source
from daq.schema import RAW_TOPIC, RawFrame


@dataclass(frozen=True)
class PlayConfig:
    rate: float = 1.0
    loop: bool = False
    max_loops: int | None = None  # with loop: stop after this many passes (None: until stopped)
    start_offset_s: float = 0.0
    duration_s: float | None = None
    include_ids: frozenset[int] | None = None
    exclude_ids: frozenset[int] = frozenset()
    #: python-can style id filters (``--filter``), on top of the id lists
    can_filter: CanFilters = field(default_factory=CanFilters)
    #: busy-wait this long before each frame; 0.2 ms beats 1 ms on a loaded machine, where the
    #: scheduler treats a thread that never sleeps as a CPU hog and preempts it for whole slices
    spin_s: float = 2e-4
    #: play from a SCHED_FIFO thread where permitted (like ``chrt -f 10 canplayer``), so other
    #: load on the machine cannot preempt the scheduler; falls back silently otherwise
    realtime: bool = False

    def __post_init__(self) -> None:
        for name in ("rate", "start_offset_s", "duration_s", "spin_s"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ConfigError(f"{name} must be a finite number, got {value}")
        if not self.rate > 0:
            raise ConfigError(f"rate must be > 0, got {self.rate}")
        if self.start_offset_s < 0:
            raise ConfigError(f"start offset must be >= 0 s, got {self.start_offset_s}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ConfigError(f"duration must be > 0 s, got {self.duration_s}")
        if self.max_loops is not None and self.max_loops < 1:
            raise ConfigError(f"max_loops must be >= 1, got {self.max_loops}")
        if not 0 <= self.spin_s <= 0.05:
            raise ConfigError(f"spin time must be 0..50 ms, got {self.spin_s}")


@dataclass(frozen=True)
class PlayReport:
    """What was played and how well the schedule was kept (errors in seconds)."""

    path: str
    frames_in_file: int
    frames_selected: int  # per pass, after offset/duration/id filters
    frames_sent: int
    error_frames_skipped: int
    loops: int
    recording_span_s: float  # of the selected frames, one pass
    wall_s: float
    timing_error_p50_s: float
    timing_error_p99_s: float
    timing_error_max_s: float
    timing_error_mean_s: float
    late_over_1ms: int
    stopped: bool
    realtime: bool = False  # played from a SCHED_FIFO thread
    startup_s: float = 0.0  # from run() to the first frame's due time (reading the head start)

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "frames_in_file": self.frames_in_file,
            "frames_selected": self.frames_selected,
            "frames_sent": self.frames_sent,
            "error_frames_skipped": self.error_frames_skipped,
            "loops": self.loops,
            "recording_span_s": self.recording_span_s,
            "wall_s": self.wall_s,
            "timing_error_s": {
                "p50": self.timing_error_p50_s,
                "p99": self.timing_error_p99_s,
                "max": self.timing_error_max_s,
                "mean": self.timing_error_mean_s,
            },
            "late_over_1ms": self.late_over_1ms,
            "stopped": self.stopped,
            "realtime": self.realtime,
            "startup_s": self.startup_s,
        }

    def format(self) -> str:
        return (
            f"played {self.frames_sent} frames ({self.frames_selected} per pass, "
            f"{self.loops} pass(es)) of {self.path} in {self.wall_s:.3f} s; "
            f"timing error p50 {self.timing_error_p50_s * 1e6:.0f} µs, "
            f"p99 {self.timing_error_p99_s * 1e6:.0f} µs, "
            f"max {self.timing_error_max_s * 1e6:.0f} µs; first frame after "
            f"{self.startup_s:.3f} s"
            + (f"; {self.error_frames_skipped} error frames skipped"
               if self.error_frames_skipped else "")
            + ("; stopped" if self.stopped else "")
        )


def load_frames(path: str | Path) -> list[RawFrame]:
    """Every raw frame of a recording in file (receive) order, all in memory (tests, tools);
    the player streams instead. RecordingError names the file."""
    with open_source(path) as src:
        return list(src.frames())


def select_frames(frames: Iterable[RawFrame], config: PlayConfig,
                  t0_ns: int | None = None) -> Iterator[RawFrame]:
    """Apply start offset, duration and id filters (times relative to ``t0_ns``, by default
    the first frame), lazily."""
    lo = hi = None
    for f in frames:
        if lo is None:
            t0 = f.t_ns if t0_ns is None else t0_ns
            lo = t0 + round(config.start_offset_s * 1e9)
            hi = None if config.duration_s is None else lo + round(config.duration_s * 1e9)
        if f.t_ns < lo or (hi is not None and f.t_ns >= hi):
            continue
        if config.include_ids is not None and f.arbitration_id not in config.include_ids:
            continue
        if f.arbitration_id in config.exclude_ids:
            continue
        if config.can_filter and not config.can_filter.matches(f.arbitration_id):
            continue
        yield f


#: frames decoded ahead of the schedule at most: bounds memory whatever the file's length
LOOKAHEAD_FRAMES = 16384
#: frames decoded before the clock starts (or until PREFILL_MAX_S has passed): the head start
#: covers a sender that decodes slower than real time for a while (rate > 1 on a busy machine)
PREFILL_FRAMES = LOOKAHEAD_FRAMES
PREFILL_MAX_S = 0.25
#: decode the next frame only while the next send is at least this far away (one decode
#: takes 10-40 µs; reading in what would otherwise be the busy-wait keeps up at rate 2)
READ_SLACK_S = 1e-4
#: the progress callback is called at most this often (after a send, never before one)
PROGRESS_INTERVAL_S = 0.1


@dataclass(frozen=True)
class _PassEnd:
    """What one pass held, known once it is read."""

    selected: int  # frames selected, error frames included
    errors: int  # error frames skipped
    span_s: float  # recording span of the playable frames (monotone)
    count: int  # playable frames


class Player:
    """Plays one recording onto a bus (the bus is not owned; close() stops a running play).

    Frames are streamed: the player decodes them one at a time into a bounded lookahead in
    the slack before each send (no reader thread: one holding the GIL while the OS preempts
    it would delay the sender by a whole time slice), so the first frame goes out once a
    head start is read and memory does not grow with the recording. ``loop`` re-reads the
    file per pass.

    Parameters
    ----------
    path : MCAP recording with a ``/can/raw`` channel, or a CAN log (:func:`open_source`).
    bus : any python-can bus.
    config : rate, loop, offsets and filters.
    """

    def __init__(
        self, path: str | Path, bus: can.BusABC, config: PlayConfig | None = None
    ) -> None:
        self.path = Path(path)
        self.bus = bus
        self.config = config or PlayConfig()
        # open once up front: a missing, corrupt or foreign file fails here, before playing
        with open_source(self.path) as src:
            self._t0, self._t_end = src.time_range_ns()
            stats = getattr(src, "summary", None)
            counts = stats.statistics.channel_message_counts if stats and stats.statistics \
                else {}
            self._n_file = sum(int(counts.get(cid, 0)) for cid, c in stats.channels.items()
                               if c.topic == RAW_TOPIC) if stats else 0
            if self._t0 is not None:
                next(src.frames(), None)  # a foreign /can/raw schema fails here too
        self._stop = threading.Event()
        self._realtime = False
        self._first_due: float | None = None

    def __enter__(self) -> Player:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Ask a running play to stop; safe to call twice."""
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()

    @property
    def expected_frames(self) -> int | None:
        """Frames one play will send when known without reading the file (no filter, offset,
        duration or loop: every frame of the summary); else None."""
        c = self.config
        plain = (c.include_ids is None and not c.exclude_ids and c.start_offset_s == 0
                 and c.duration_s is None and not c.loop)
        return self._n_file if plain and self._n_file else None

    @property
    def frames(self) -> list[RawFrame]:
        """Frames of one pass after the filters (error frames included), read into memory."""
        with open_source(self.path) as src:
            return list(select_frames(src.frames(), self.config, self._t0))

    def _why_empty(self) -> str:
        cfg = self.config
        span_s = ((self._t_end or 0) - (self._t0 or 0)) / 1e9
        if cfg.start_offset_s > span_s:
            return (f"start offset {cfg.start_offset_s:g} s is past the end of the recording "
                    f"({span_s:.3f} s of frames)")
        return "the id filter and the time window select no frame"

    def run(self, progress: Callable[[int], None] | None = None) -> PlayReport:
        """Play (blocking) and report the timing error.

        ``progress`` is called with the number of frames sent since its last call, right after
        a send, at most every ``PROGRESS_INTERVAL_S`` of wall clock, and once at the end (a
        bar's ``update``; :attr:`expected_frames` is its total when known)."""
        cfg = self.config
        errors: list[float] = []
        clock = time.perf_counter
        # a gen-2 collection over a large heap stalls for milliseconds: none while playing
        gc_was_enabled = gc.isenabled()
        gc.disable()
        old_policy = enter_realtime() if cfg.realtime else None
        self._realtime = old_policy is not None
        wall0 = clock()
        try:
            loops, stopped, end = self._play(errors, progress)
        finally:
            if old_policy is not None:
                leave_realtime(old_policy)
            if gc_was_enabled:
                gc.enable()
        startup = self._first_due - wall0 if self._first_due is not None else 0.0
        wall = clock() - (self._first_due if self._first_due is not None else wall0)
        err = np.array(errors) if errors else np.zeros(1)
        return PlayReport(
            path=str(self.path),
            frames_in_file=self._n_file,
            frames_selected=end.selected,
            frames_sent=len(errors),
            error_frames_skipped=end.errors * max(loops, 1),
            loops=loops,
            recording_span_s=end.span_s,
            wall_s=wall,
            timing_error_p50_s=float(np.percentile(err, 50)),
            timing_error_p99_s=float(np.percentile(err, 99)),
            timing_error_max_s=float(err.max()),
            timing_error_mean_s=float(err.mean()),
            late_over_1ms=int((err > 1e-3).sum()),
            stopped=stopped,
            realtime=old_policy is not None,
            startup_s=startup,
        )

    def _play(self, errors: list[float],
              progress: Callable[[int], None] | None) -> tuple[int, bool, _PassEnd]:
        """The scheduler loop; appends each frame's timing error, returns (passes, stopped,
        what the first pass held)."""
        cfg = self.config
        # an RT thread wakes on time, and spinning at RT priority would run into the kernel's
        # RT throttling (95 % of each second): spin only the last 100 µs there
        spin = min(cfg.spin_s, 1e-4) if self._realtime else cfg.spin_s
        sleep, clock, stop, send = time.sleep, time.perf_counter, self._stop.is_set, self.bus.send
        loops = 0
        first_pass: _PassEnd | None = None
        start: float | None = None
        sent = told = 0  # frames sent; of them, told to the progress callback
        next_tick = 0.0
        look: deque[tuple[can.Message, float] | _PassEnd] = deque()
        source = self._schedule()
        more = True

        def pull() -> None:
            nonlocal more
            item = next(source, None)
            if item is None:
                more = False
            else:
                look.append(item)

        def stopped_at() -> tuple[int, bool, _PassEnd]:
            return loops, True, first_pass or _PassEnd(0, 0, 0.0, sent)

        try:
            limit = clock() + PREFILL_MAX_S
            while more and len(look) < PREFILL_FRAMES and clock() < limit and not stop():
                pull()
            while True:
                if not look:
                    if not more:
                        return loops, False, first_pass or _PassEnd(0, 0, 0.0, sent)
                    pull()
                    continue
                item = look.popleft()
                if isinstance(item, _PassEnd):
                    if first_pass is None:
                        first_pass = item
                        if item.selected == 0:
                            raise ConfigError(f"{self.path}: nothing to play: "
                                              f"{self._why_empty()}")
                    loops += 1
                    if stop():
                        return loops, True, first_pass
                    if item.count == 0 or not cfg.loop or \
                            (cfg.max_loops is not None and loops >= cfg.max_loops):
                        return loops, False, first_pass
                    # one pass lasts span + one mean frame interval: a loop keeps the spacing
                    span = item.span_s
                    period = span + (span / (item.count - 1) if item.count > 1 else 0.0)
                    assert start is not None
                    start += period / cfg.rate
                    continue
                msg, r = item
                if start is None:
                    start = clock() + 0.002
                    self._first_due = start
                due = start + r
                now = clock()
                if stop():
                    return stopped_at()
                while now < due:
                    gap = due - now
                    if gap > READ_SLACK_S and more and len(look) < LOOKAHEAD_FRAMES:
                        pull()  # read ahead in the slack
                    elif gap > spin:
                        sleep(min(gap - spin, 0.1))
                        if stop():
                            return stopped_at()
                    now = clock()
                errors.append(now - due)
                try:
                    send(msg)
                except can.CanError as exc:
                    raise BusError(f"play of {self.path}: send of "
                                   f"0x{msg.arbitration_id:X} failed: {exc}") from exc
                sent += 1
                if progress is not None and now >= next_tick:
                    progress(sent - told)
                    told, next_tick = sent, now + PROGRESS_INTERVAL_S
        finally:
            source.close()
            if progress is not None and sent > told:
                progress(sent - told)

    def _schedule(self) -> Generator[tuple[can.Message, float] | _PassEnd, None, None]:
        """(message, due offset in s) per playable frame, then a :class:`_PassEnd`, per pass;
        the file is re-opened for each pass."""
        cfg = self.config
        passes = 0
        while True:
            selected = errors = count = 0
            first: int | None = None
            rel = 0.0
            with open_source(self.path) as src:
                lo = hi = None
                if self._t0 is not None:  # cut by time before decoding: an offset costs nothing
                    lo = self._t0 + round(cfg.start_offset_s * 1e9)
                    hi = None if cfg.duration_s is None else lo + round(cfg.duration_s * 1e9)
                inc, exc, flt = cfg.include_ids, cfg.exclude_ids, cfg.can_filter
                for t_ns, msg in src.bus_frames(lo, hi):
                    if (inc is not None and msg.arbitration_id not in inc) or \
                            msg.arbitration_id in exc or \
                            (flt and not flt.matches(msg.arbitration_id)):
                        continue
                    selected += 1
                    if msg.is_error_frame:
                        errors += 1
                        continue
                    if first is None:
                        first = t_ns
                    rel = max(rel, (t_ns - first) / 1e9)  # monotone if the clock stepped back
                    count += 1
                    yield msg, rel / cfg.rate
            yield _PassEnd(selected, errors, rel, count)
            passes += 1
            if count == 0 or not cfg.loop or (cfg.max_loops is not None
                                               and passes >= cfg.max_loops):
                return


def enter_realtime(priority: int = 10) -> tuple[int, int] | None:
    """Switch the calling thread to SCHED_FIFO; returns the old (policy, priority) or None."""
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):  # not Linux, or no CAP_SYS_NICE / RLIMIT_RTPRIO
        return None
    return old


def leave_realtime(old: tuple[int, int]) -> None:
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, old[0], os.sched_param(old[1]))


def play(
    path: str | Path, bus: can.BusABC, config: PlayConfig | None = None
) -> PlayReport:
    """Play a recording onto ``bus`` (blocking); see :class:`Player`."""
    with Player(path, bus, config) as r:
        return r.run()


def parse_ids(text: str | None) -> frozenset[int] | None:
    """``"110,120,0x300"`` -> ids; bare numbers are hex as in candump/canplayer."""
    if text is None:
        return None
    out = set()
    for item in text.replace(" ", "").split(","):
        if not item:
            continue
        try:
            out.add(int(item, 16))
        except ValueError:
            raise ConfigError(f"bad CAN id {item!r} (hex, e.g. 110 or 0x110)") from None
    if not out:
        raise ConfigError(f"empty id list {text!r}")
    return frozenset(out)


def ids_str(ids: Collection[int]) -> str:
    return ",".join(f"{i:03X}" for i in sorted(ids))
