"""Replay an MCAP recording's raw frames onto any python-can bus with the original timing.

Like ``canplayer`` and ``ros2 bag play``: ``rate`` factor, ``loop``, ``start_offset_s``,
``duration_s`` and an id filter. Scheduling is absolute: frame k is due at
``t_start + (t_k - t_0) / rate`` on ``perf_counter``, so sleep overshoot never accumulates. The
player sleeps until ``spin_s`` (0.2 ms) before a frame is due and busy-waits the rest. A frame
that is already late is sent at once (a burst catches up; nothing is skipped). The garbage
collector is paused while playing, and ``realtime`` plays from a SCHED_FIFO thread.

The timing error of every frame (actual send time − scheduled, measured just before
``bus.send``) is summarised in the returned :class:`ReplayReport`.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import threading
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from daq.errors import BusError, ConfigError, RecordingError
from daq.mcapio import iter_raw
from daq.schema import RawFrame


@dataclass(frozen=True)
class ReplayConfig:
    rate: float = 1.0
    loop: bool = False
    max_loops: int | None = None  # with loop: stop after this many passes (None: until stopped)
    start_offset_s: float = 0.0
    duration_s: float | None = None
    include_ids: frozenset[int] | None = None
    exclude_ids: frozenset[int] = frozenset()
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
class ReplayReport:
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
        }

    def format(self) -> str:
        return (
            f"played {self.frames_sent} frames ({self.frames_selected} per pass, "
            f"{self.loops} pass(es)) of {self.path} in {self.wall_s:.3f} s; "
            f"timing error p50 {self.timing_error_p50_s * 1e6:.0f} µs, "
            f"p99 {self.timing_error_p99_s * 1e6:.0f} µs, "
            f"max {self.timing_error_max_s * 1e6:.0f} µs"
            + (f"; {self.error_frames_skipped} error frames skipped"
               if self.error_frames_skipped else "")
            + ("; stopped" if self.stopped else "")
        )


def load_frames(path: str | Path) -> list[RawFrame]:
    """Every raw frame of a recording in file (receive) order; RecordingError names the file."""
    try:
        return list(iter_raw(path))
    except RecordingError:
        raise
    except (ValueError, KeyError, TypeError) as exc:  # bad JSON payload on /can/raw
        raise RecordingError(f"{path}: bad raw frame on /can/raw: {exc}") from exc


def select_frames(frames: Sequence[RawFrame], config: ReplayConfig) -> list[RawFrame]:
    """Apply start offset, duration and id filters (times relative to the first frame)."""
    if not frames:
        return []
    t0 = frames[0].t_ns
    lo = t0 + round(config.start_offset_s * 1e9)
    hi = None if config.duration_s is None else lo + round(config.duration_s * 1e9)
    out = []
    for f in frames:
        if f.t_ns < lo or (hi is not None and f.t_ns >= hi):
            continue
        if config.include_ids is not None and f.arbitration_id not in config.include_ids:
            continue
        if f.arbitration_id in config.exclude_ids:
            continue
        out.append(f)
    return out


def to_message(f: RawFrame) -> can.Message:
    return can.Message(
        arbitration_id=f.arbitration_id,
        data=f.data,
        is_extended_id=f.is_extended_id,
        dlc=f.dlc if f.dlc is not None else len(f.data),
        is_fd=f.is_fd,
        bitrate_switch=f.bitrate_switch,
        error_state_indicator=f.error_state_indicator,
        is_remote_frame=f.is_remote_frame,
    )


class Replayer:
    """Plays one recording onto a bus (the bus is not owned; close() stops a running replay).

    Parameters
    ----------
    path : MCAP recording with a ``/can/raw`` channel.
    bus : any python-can bus.
    config : rate, loop, offsets and filters.
    """

    def __init__(
        self, path: str | Path, bus: can.BusABC, config: ReplayConfig | None = None
    ) -> None:
        self.path = Path(path)
        self.bus = bus
        self.config = config or ReplayConfig()
        self._all = load_frames(self.path)
        self._stop = threading.Event()
        self._realtime = False

    def __enter__(self) -> Replayer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Ask a running replay to stop; safe to call twice."""
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()

    @property
    def frames(self) -> list[RawFrame]:
        """Frames of one pass after the filters (error frames included, they are skipped)."""
        return select_frames(self._all, self.config)

    def _why_empty(self) -> str:
        cfg = self.config
        span_s = (self._all[-1].t_ns - self._all[0].t_ns) / 1e9
        if cfg.start_offset_s > span_s:
            return (f"start offset {cfg.start_offset_s:g} s is past the end of the recording "
                    f"({span_s:.3f} s of frames)")
        return "the id filter and the time window select no frame"

    def run(self) -> ReplayReport:
        """Play (blocking) and report the timing error."""
        cfg = self.config
        sel = self.frames
        if self._all and not sel:
            raise ConfigError(f"{self.path}: nothing to play: {self._why_empty()}")
        playable = [f for f in sel if not f.is_error_frame]
        skipped = len(sel) - len(playable)
        msgs = [to_message(f) for f in playable]
        if playable:
            t0 = playable[0].t_ns
            # monotone schedule even if the recorded clock stepped back
            rel = np.maximum.accumulate(
                np.array([(f.t_ns - t0) / 1e9 for f in playable])
            ) / cfg.rate
        else:
            rel = np.zeros(0)
        span = float(rel[-1] * cfg.rate) if len(rel) else 0.0
        # one pass lasts span + one mean frame interval, so a loop keeps the frame spacing
        period = span + (span / (len(rel) - 1) if len(rel) > 1 else 0.0)
        errors: list[float] = []
        clock = time.perf_counter
        rel_s = [float(r) for r in rel]
        # a gen-2 collection over a large heap stalls for milliseconds: none while playing
        gc_was_enabled = gc.isenabled()
        gc.disable()
        old_policy = enter_realtime() if cfg.realtime else None
        self._realtime = old_policy is not None
        wall0 = clock()
        try:
            loops, stopped = self._play(msgs, rel_s, wall0 + 0.002, period / cfg.rate, errors)
        finally:
            if old_policy is not None:
                leave_realtime(old_policy)
            if gc_was_enabled:
                gc.enable()
        wall = clock() - wall0
        err = np.array(errors) if errors else np.zeros(1)
        return ReplayReport(
            path=str(self.path),
            frames_in_file=len(self._all),
            frames_selected=len(sel),
            frames_sent=len(errors),
            error_frames_skipped=skipped * max(loops, 1),
            loops=loops,
            recording_span_s=span,
            wall_s=wall,
            timing_error_p50_s=float(np.percentile(err, 50)),
            timing_error_p99_s=float(np.percentile(err, 99)),
            timing_error_max_s=float(err.max()),
            timing_error_mean_s=float(err.mean()),
            late_over_1ms=int((err > 1e-3).sum()),
            stopped=stopped,
            realtime=old_policy is not None,
        )


    def _play(
        self, msgs: list[can.Message], rel_s: list[float], start: float, period_s: float,
        errors: list[float],
    ) -> tuple[int, bool]:
        """The scheduler loop; appends each frame's timing error, returns (passes, stopped)."""
        cfg = self.config
        # an RT thread wakes on time, and spinning at RT priority would run into the kernel's
        # RT throttling (95 % of each second): spin only the last 100 µs there
        spin = min(cfg.spin_s, 1e-4) if self._realtime else cfg.spin_s
        sleep, clock, stop, send = time.sleep, time.perf_counter, self._stop.is_set, self.bus.send
        loops = 0
        while msgs:
            for msg, r in zip(msgs, rel_s, strict=True):
                due = start + r
                now = clock()
                if stop():
                    return loops, True
                while now < due:
                    gap = due - now
                    if gap > spin:
                        sleep(min(gap - spin, 0.1))
                        if stop():
                            return loops, True
                    now = clock()
                errors.append(now - due)
                try:
                    send(msg)
                except can.CanError as exc:
                    raise BusError(f"replay of {self.path}: send of 0x{msg.arbitration_id:X} "
                                   f"failed: {exc}") from exc
            loops += 1
            if stop():
                return loops, True
            if not cfg.loop or (cfg.max_loops is not None and loops >= cfg.max_loops):
                break
            start += period_s
        return loops, False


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


def replay(
    path: str | Path, bus: can.BusABC, config: ReplayConfig | None = None
) -> ReplayReport:
    """Play a recording onto ``bus`` (blocking); see :class:`Replayer`."""
    with Replayer(path, bus, config) as r:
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
