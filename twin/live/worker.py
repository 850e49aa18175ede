"""Run an :class:`~twin.live.online.OnlineTwin` on its own thread, measuring the live lag.

A recorder's receive thread hands every sample and event to :meth:`OnlineWorker.put` (a queue
put, well under a microsecond); the worker thread batches them, steps the twin and passes each
:class:`~twin.live.online.TwinChunk` to a consumer (the live dashboard), then takes the lag of every
simulated sample: the time from its frame's receive stamp to the moment the consumer returned.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.codec import CodecEvent, DecodedSample
from twin.live.online import IntArray, OnlineTwin, TwinChunk

#: A consumer: gets each chunk; returns the receive stamps (k,) of the simulated samples it
#: delivered by now, or None for "all of this chunk's".
OnChunk = Callable[[TwinChunk], "IntArray | None"]


@dataclass(frozen=True)
class LagSummary:
    """Arrival (frame receive time) -> simulated partner logged, over all simulated samples."""

    samples: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    worker_cpu_s: float
    steps: int

    def to_dict(self) -> dict[str, float]:
        return {"samples": self.samples, "p50_ms": self.p50_ms, "p99_ms": self.p99_ms,
                "max_ms": self.max_ms, "worker_cpu_s": self.worker_cpu_s, "steps": self.steps}

    def format(self) -> str:
        if not self.samples:
            return "twin lag: no simulated samples"
        return (f"twin lag (receive -> simulated sample logged) over {self.samples} samples: "
                f"p50 {self.p50_ms:.1f} ms, p99 {self.p99_ms:.1f} ms, max {self.max_ms:.1f} ms; "
                f"twin thread CPU {self.worker_cpu_s:.2f} s in {self.steps} steps")


class OnlineWorker:
    """An OnlineTwin on its own thread behind a queue; a context manager, close() safe twice.

    :meth:`put` (use it as a recorder listener) only queues. The worker takes everything
    queued, feeds the twin, steps it, and calls ``on_chunk(chunk)`` on its thread, at most once
    per ``interval_s`` (batching keeps the per-step cost of the consumer, e.g. the dashboard,
    bounded). The lag of each simulated sample is taken when it has been delivered, against
    its receive time ``rx_t_ns`` (epoch ns, the clock of :func:`time.time_ns`): when
    ``on_chunk`` returns ``None``, the chunk's simulated samples count as delivered on return;
    a consumer that holds samples back (to send larger batches) returns instead the receive
    stamps of those it has just sent, and hands over the rest from ``on_close()`` (called after
    the last step). An exception in the twin or the consumer is kept in :attr:`errors`; the
    worker goes on. Not started, it can be driven from one thread instead: :meth:`run_batch`
    per batch, then :meth:`close`.
    """

    def __init__(self, twin: OnlineTwin, on_chunk: OnChunk | None = None,
                 *, interval_s: float = 0.01, clock_ns: Callable[[], int] | None = None,
                 on_close: Callable[[], IntArray] | None = None) -> None:
        self.twin = twin
        self._on_chunk = on_chunk
        self._on_close = on_close
        self._interval = interval_s
        self._clock = clock_ns or time.time_ns
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._lags: list[IntArray] = []
        self._steps = 0
        self._cpu_s = 0.0
        self.errors: list[str] = []
        self._thread = threading.Thread(target=self._run, name="rigtwin-online-twin",
                                        daemon=True)
        self._started = False
        self._batched = False
        self._closed = False

    def __enter__(self) -> OnlineWorker:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        if not self._started:
            self._started = True
            self._thread.start()

    def put(self, item: DecodedSample | CodecEvent | Any) -> None:
        """Queue one sample or event (cheap; any thread)."""
        self._queue.put(item)

    __call__ = put

    def _drain(self, block_s: float) -> list[Any]:
        items: list[Any] = []
        try:
            items.append(self._queue.get(timeout=block_s))
            while True:
                items.append(self._queue.get_nowait())
        except queue.Empty:
            pass
        return items

    def run_batch(self, items: list[Any]) -> None:
        """Feed ``items``, step and deliver, on the calling thread (for a worker not started:
        a caller with its own loop, e.g. the twin's child process, which needs no second
        thread contending for its GIL)."""
        if self._started:
            raise RuntimeError("OnlineWorker.run_batch: the worker thread is running")
        self._batched = True
        cpu0 = time.thread_time()
        self._once(items)
        self._cpu_s += time.thread_time() - cpu0

    def _once(self, items: list[Any]) -> None:
        try:
            for it in items:
                self.twin.feed(it)
            chunk = self.twin.step()
            if chunk.size or chunk.accel_t_ns.size or chunk.events:
                sent = None if self._on_chunk is None else self._on_chunk(chunk)
                if sent is None:
                    sent = chunk.rx_t_ns[chunk.simulated]
                if sent.size:
                    self._lags.append(self._clock() - sent)
            self._steps += 1
        except Exception as exc:  # keep following the test; report at the end
            if len(self.errors) < 20:
                self.errors.append(f"{type(exc).__name__}: {exc}")

    def _run(self) -> None:
        cpu0 = time.thread_time()
        next_t = time.monotonic()
        while not self._stop.is_set():
            items = self._drain(0.05)
            if items:
                self._once(items)
            next_t = max(next_t + self._interval, time.monotonic())
            wait = next_t - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
        self._finish()
        self._cpu_s += time.thread_time() - cpu0

    def _finish(self) -> None:
        self._once(self._drain(0.0))
        if self._on_close is not None:
            try:
                sent = self._on_close()
                if sent.size:
                    self._lags.append(self._clock() - sent)
            except Exception as exc:
                self.errors.append(f"{type(exc).__name__}: {exc}")

    def close(self) -> LagSummary:
        """Process what is queued, stop the thread, and return the lag summary."""
        if not self._closed:
            self._closed = True
            self._stop.set()
            if self._started:
                self._thread.join()
            elif self._batched:  # driven by run_batch: finish on this thread
                cpu0 = time.thread_time()
                self._finish()
                self._cpu_s += time.thread_time() - cpu0
        return self.summary()

    def lag_ms(self) -> NDArray[np.float64]:
        """Lag of every simulated sample so far, in the order logged, shape (n,)."""
        if not self._lags:
            return np.zeros(0)
        return np.asarray(np.concatenate(self._lags) * 1e-6, dtype=np.float64)

    def summary(self) -> LagSummary:
        lag = self.lag_ms()
        if not lag.size:
            return LagSummary(0, math.nan, math.nan, math.nan, self._cpu_s, self._steps)
        return LagSummary(int(lag.size), float(np.percentile(lag, 50)),
                          float(np.percentile(lag, 99)), float(lag.max()), self._cpu_s,
                          self._steps)
