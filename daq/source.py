"""One streaming interface over recordings, whatever their format.

A :class:`RecordingSource` hands out the raw frames and the events of a recording in the order
received and its decoded samples in sample-time order, as iterators, optionally limited to a
time window, holding only a bounded part of the file in memory (for MCAP: the chunks
overlapping the current position).
``rigtwin play`` streams :meth:`RecordingSource.frames`; ``rigtwin replay`` reads
:meth:`RecordingSource.signal_table` (numpy columns per message: vectorised straight from the
chunks for format 2, built from :meth:`~RecordingSource.samples` by :func:`sample_table` for
logs and format 1) over the analysis window only; ``export`` and ``info`` stream.

The implementations: :class:`daq.mcapio.McapSource` (the MCAP the recorder writes) and
:class:`daq.logsource.LogSource` (any log python-can's ``LogReader`` reads: BLF, ASC, candump,
CSV, TRC, SQLite, MF4, decoded with :class:`daq.codec.Codec`). Another format plugs in by
implementing the protocol and a branch in :func:`daq.readers.open_source`.

Lost data is described format-neutrally by :class:`DataGap` records, built from the events by
:func:`data_gaps`: a chunk that ``rigtwin recover`` had to skip, a time gap (the sender stalled,
frames carry on later than their counters say) and frames dropped on the way (counter gaps).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    import can

    from daq.codec import DecodedSample
    from daq.mcapio import Event
    from daq.schema import RawFrame

#: one message's samples as columns: t_ns int64 (n,), signal names, values float64 (n_sig, n)
SignalColumns = tuple[np.ndarray, tuple[str, ...], np.ndarray]

#: kinds of :class:`DataGap`
LOST_CHUNK = "lost chunk"
TIME_GAP = "time gap"
DROPPED = "dropped frames"


class RecordingSource(Protocol):
    """A recording read as time-ordered streams; a context manager, close() safe twice."""

    path: Path

    def frames(self, start_ns: int | None = None,
               end_ns: int | None = None) -> Iterator[RawFrame]:
        """Raw frames with ``start_ns <= t_ns < end_ns``, in the order received."""
        ...

    def bus_frames(self, start_ns: int | None = None,
                   end_ns: int | None = None) -> Iterator[tuple[int, can.Message]]:
        """The same frames as ``(t_ns, python-can message)``, what a player sends (a
        python-can ``LogReader`` source yields these natively)."""
        ...

    def samples(self, messages: Iterable[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[DecodedSample]:
        """Decoded samples (of the given messages, all when None) by sample time."""
        ...

    def signal_table(self, messages: Iterable[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None) -> dict[str, SignalColumns]:
        """The samples of :meth:`samples` as columns: message -> ``(t_ns, signal names,
        values)``, ``t_ns`` int64 (n,) by sample time, ``values`` float64 (n_signals, n), NaN
        where a sample lacks a signal (or holds no number)."""
        ...

    def events(self) -> Iterator[Event]:
        """Every event of the recording, in the order written."""
        ...

    def metadata(self) -> dict[str, dict[str, str]]:
        ...

    def time_range_ns(self) -> tuple[int | None, int | None]:
        """Receive times of the first and last raw frame (None, None when there is none)."""
        ...

    def close(self) -> None:
        ...

    def __enter__(self) -> RecordingSource:
        ...

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        ...


@dataclass(frozen=True)
class DataGap:
    """A stretch of time with data missing, from the events of a recording."""

    start_ns: int
    end_ns: int
    kind: str  # LOST_CHUNK, TIME_GAP or DROPPED
    source: str  # message name, or "recover"
    detail: str
    frames: int | None = None  # frames known lost (None: unknown)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def overlaps(self, lo_ns: int, hi_ns: int) -> bool:
        return self.start_ns < hi_ns and self.end_ns > lo_ns

    def format(self, t0_ns: int | None = None) -> str:
        ref = self.start_ns if t0_ns is None else t0_ns
        at = (self.start_ns - ref) / 1e9
        what = f"{self.frames} frames" if self.frames is not None else "data"
        return (f"{self.kind} {self.source}: {what} missing over {self.duration_s:.4f} s "
                f"from {'+' if t0_ns is not None else ''}{at:.4f} s ({self.detail})")

    def to_json(self) -> dict[str, Any]:
        return {"start_ns": self.start_ns, "end_ns": self.end_ns, "kind": self.kind,
                "source": self.source, "detail": self.detail, "frames": self.frames,
                "duration_s": self.duration_s}


def data_gaps(events: Iterable[Event]) -> list[DataGap]:
    """Every gap the events describe, by start time (a repeated or late frame is no gap)."""
    out: list[DataGap] = []
    for ev in events:
        if ev.kind != "gap":
            continue
        d = ev.data
        lo, hi = d.get("start_ns"), d.get("end_ns")
        reason = str(d.get("reason", ""))
        if reason == "lost chunk" and isinstance(lo, int) and isinstance(hi, int):
            out.append(DataGap(lo, hi, LOST_CHUNK, ev.source or "recover", ev.detail,
                               d.get("frames") if isinstance(d.get("frames"), int) else None))
        elif reason == "time gap" and isinstance(lo, int) and isinstance(hi, int):
            out.append(DataGap(lo, hi, TIME_GAP, ev.source, ev.detail))
        elif isinstance(d.get("dropped"), int) and d["dropped"] > 0:
            lo = lo if isinstance(lo, int) else ev.t_ns
            out.append(DataGap(lo, ev.t_ns, DROPPED, ev.source, ev.detail, int(d["dropped"])))
    return sorted(out, key=lambda g: g.start_ns)


def sample_table(samples: Iterable[DecodedSample]) -> dict[str, SignalColumns]:
    """:meth:`RecordingSource.signal_table` from a stream of samples (the per-sample path of
    logs and format 1): signals in first-seen order, rows sorted by time (stable)."""
    times: dict[str, list[int]] = {}
    cols: dict[str, dict[str, list[float]]] = {}
    nan = math.nan
    for s in samples:
        t = times.setdefault(s.message, [])
        c = cols.setdefault(s.message, {})
        n = len(t)
        t.append(s.t_ns)
        for k, v in s.values.items():
            col = c.get(k)
            if col is None:
                col = c[k] = [nan] * n  # a signal first seen late: NaN before
            col.append(nan if v is None or isinstance(v, str) else float(v))
        for col in c.values():
            if len(col) == n:  # a sample lacking the signal
                col.append(nan)
    out: dict[str, SignalColumns] = {}
    for msg, tl in times.items():
        t_arr = np.asarray(tl, dtype=np.int64)
        order = np.argsort(t_arr, kind="stable")
        names = tuple(cols[msg])
        vals = np.array([cols[msg][k] for k in names], dtype=np.float64).reshape(
            len(names), len(tl))
        out[msg] = (t_arr[order], names, vals[:, order])
    return out
