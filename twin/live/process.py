"""Run the online twin and its consumer in a child process: its own interpreter, its own GIL.

In one interpreter the receive thread (decoding ~4,000 frames/s) and the twin thread (solver
plus dashboard logging) take turns on one GIL, and every numpy or Rerun call that drops it costs
the twin thread a wait to get it back. :class:`OnlineProcess` moves the twin side to a child
process (``spawn``: a clean interpreter, no threads inherited): the receive thread only appends
each item to a list (a sample as a plain tuple) and hands a batch to a
:class:`multiprocessing.Queue` every ``interval_s`` (its feeder thread pickles it). The child's
one thread takes each batch off the queue and steps an :class:`~twin.live.worker.OnlineWorker`
with it at once (so a sample waits for one batching, not also for a step tick), and measures
the lag on the same clock (epoch ns) as in the receiving process.

The child is built by ``setup()``, a picklable zero-argument callable (e.g. a
:func:`functools.partial` of a module-level function) returning ``(twin, on_chunk, on_close,
finish)`` (the first three as for :class:`~twin.live.worker.OnlineWorker`);
``finish()`` runs in the child at the end and its (picklable) return value comes back in
:attr:`ProcessResult.consumer`.
"""

from __future__ import annotations

import gc
import multiprocessing as mp
import queue
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.codec import DecodedSample
from daq.play import enter_realtime
from twin.errors import ExperimentError
from twin.live.online import IntArray, OnlineTwin, ReleaseInfo
from twin.live.worker import LagSummary, OnChunk, OnlineWorker

#: what the receiving process sends: (new {code: (message, signal names)}, rows), a row
#: being (code, t_ns, rx_t_ns, counter, values) for a sample, or an event object
_Batch = tuple[dict[int, tuple[str, tuple[str, ...]]], list[Any]]

#: builds (twin, on_chunk, on_close, finish) in the child; see OnlineWorker for the first three
Setup = Callable[[], tuple[OnlineTwin, OnChunk | None, Callable[[], IntArray] | None,
                           Callable[[], Any]]]


@dataclass(frozen=True)
class ProcessResult:
    """What the child reports at the end."""

    lag: LagSummary
    lag_ms: NDArray[np.float64]  # (n,) per simulated sample, in the order logged
    errors: tuple[str, ...]  # the worker's and the twin's
    tests: tuple[ReleaseInfo, ...]
    consumer: Any  # finish()'s return value
    process_cpu_s: float  # the child as a whole
    reader_cpu_s: float  # of which taking the batches off the queue and unpacking them


def _unpack(batch: _Batch, schemas: dict[int, tuple[str, tuple[str, ...]]]) -> list[Any]:
    """The items of a packed batch, in order (see :meth:`OnlineProcess.put`)."""
    new, rows = batch
    schemas.update(new)
    out: list[Any] = []
    for row in rows:
        if type(row) is tuple:
            msg, keys = schemas[row[0]]
            out.append(DecodedSample(msg, row[1], row[2], row[3], dict(zip(keys, row[4],
                                                                         strict=True))))
        else:
            out.append(row)
    return out


def _child(setup: Setup, inbox: Any, outbox: Any, interval_s: float,
           realtime_priority: int) -> None:
    try:
        twin, on_chunk, on_close, finish = setup()
    except BaseException as exc:  # reported to the parent, which raises it there
        outbox.put(("error", f"{type(exc).__name__}: {exc}"))
        return
    # One thread only: a second one (a queue reader) would make the twin wait for the GIL
    # after every numpy or Rerun call that drops it; its default wait is 5 ms.
    sys.setswitchinterval(0.0005)
    gc.freeze()  # the model, solver tables and dashboard are never garbage
    if realtime_priority:  # SCHED_FIFO where permitted: other load on the PC cannot delay it
        enter_realtime(realtime_priority)
    outbox.put(("ready", None))
    proc0 = time.process_time()
    worker = OnlineWorker(twin, on_chunk, interval_s=interval_s, on_close=on_close)
    schemas: dict[int, tuple[str, tuple[str, ...]]] = {}
    read_s = 0.0
    while True:
        t0 = time.thread_time()
        batch = inbox.get()
        if batch is None:
            break
        items = _unpack(batch, schemas)
        read_s += time.thread_time() - t0
        worker.run_batch(items)
    lag = worker.close()
    errors = [*worker.errors, *twin.errors]
    try:
        consumer = finish()
    except Exception as exc:
        consumer = None
        errors.append(f"finishing the consumer: {type(exc).__name__}: {exc}")
    outbox.put(("done", ProcessResult(lag, worker.lag_ms(), tuple(errors), tuple(twin.tests),
                                      consumer, time.process_time() - proc0, read_s)))


class OnlineProcess:
    """The online twin in a child process; a context manager whose close() is safe twice.

    Parameters
    ----------
    setup : picklable; builds (twin, on_chunk, finish) in the child (see module doc).
    interval_s : how often a batch is sent (the child steps the twin on each).
    flush_s : longest time an item waits in this process before it is sent (default:
        ``interval_s``).
    realtime_priority : run the child at this SCHED_FIFO priority where permitted (0: no).
    ready_timeout_s : how long :meth:`start` waits for the child to be set up.
    """

    def __init__(self, setup: Setup, *, interval_s: float = 0.01, flush_s: float | None = None,
                 ready_timeout_s: float = 120.0, start_method: str = "spawn",
                 realtime_priority: int = 0) -> None:
        ctx: Any = mp.get_context(start_method)
        self._inbox: Any = ctx.Queue()
        self._outbox: Any = ctx.Queue()
        self._proc = ctx.Process(target=_child, name="rigtwin-online-twin", daemon=True,
                                 args=(setup, self._inbox, self._outbox, interval_s,
                                       realtime_priority))
        self._flush_s = interval_s if flush_s is None else flush_s
        self._ready_s = ready_timeout_s
        self._buf: list[Any] = []
        self._codes: dict[tuple[str, tuple[str, ...]], int] = {}
        self._new: dict[int, tuple[str, tuple[str, ...]]] = {}
        self._last = time.monotonic()
        self._result: ProcessResult | None = None
        self._started = False
        self._closed = False

    def __enter__(self) -> OnlineProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _get(self, timeout_s: float, what: str) -> tuple[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                msg: tuple[str, Any] = self._outbox.get(timeout=0.2)
                return msg
            except queue.Empty:
                if not self._proc.is_alive():
                    raise ExperimentError(f"online twin process exited ({self._proc.exitcode}) "
                                          f"before {what}") from None
                if time.monotonic() > deadline:
                    raise ExperimentError(f"online twin process: no {what} within "
                                          f"{timeout_s:g} s") from None

    def start(self) -> None:
        """Start the child and wait until its twin (and dashboard) are set up."""
        if self._started:
            return
        self._started = True
        self._proc.start()
        try:
            kind, detail = self._get(self._ready_s, "start-up")
        except ExperimentError:
            self._abandon()
            raise
        if kind != "ready":
            self._abandon()
            raise ExperimentError(f"online twin process could not start: {detail}")

    def _abandon(self) -> None:
        self._closed = True
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._inbox.close()
        self._outbox.close()

    def put(self, item: Any) -> None:
        """Queue one sample or event (receive thread: a list append, a queue put per batch).

        A sample goes as a plain tuple (code, t_ns, rx_t_ns, counter, values), its message
        name and signal names once per batch that first uses them: a third of the cost of
        pickling the DecodedSample, on the receive thread's GIL.
        """
        buf = self._buf
        if type(item) is DecodedSample:
            vals = item.values
            key = (item.message, tuple(vals))
            code = self._codes.get(key)
            if code is None:
                code = self._codes[key] = len(self._codes)
                self._new[code] = key
            buf.append((code, item.t_ns, item.rx_t_ns, item.counter, tuple(vals.values())))
        else:
            buf.append(item)
        now = time.monotonic()
        if now - self._last >= self._flush_s or len(buf) >= 1024:
            self._send()
            self._last = now

    def _send(self) -> None:
        self._inbox.put((self._new, self._buf))
        self._buf = []
        self._new = {}

    __call__ = put

    def close(self, timeout_s: float = 120.0) -> ProcessResult | None:
        """Send what is left, let the child finish and return its result (None: no child)."""
        if self._closed:
            return self._result
        self._closed = True
        if not self._started:
            return None
        try:
            if self._buf:
                self._send()
            self._inbox.put(None)
            kind, res = self._get(timeout_s, "result")
            if kind == "done":
                self._result = res
        finally:
            self._abandon()
        return self._result
