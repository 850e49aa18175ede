"""The writer side of the ``batched`` layout (:mod:`daq.proto.batch`): frames and samples are
collected per batch window and written as one MCAP message per topic when the window closes.

A window opens at the receive time of its first frame and closes at the first frame received
``interval_ns`` later (or when the sink closes its chunk, or the file): every batch of one
window is written together, raw frames first, each with publish time = the window's start.
A reader restores the arrival order across topics from that (the windows are in file order)
and the per-sample receive times. A crash loses the open window with the open chunk.

Private to :mod:`daq.mcapwrite`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from operator import itemgetter
from typing import Any

import can
import numpy as np

from daq.codec import DecodedSample
from daq.proto.batch import encode_raw_batch, encode_sample_batch
from daq.proto.schemas import SignalSpec

__all__ = ["BATCH_INTERVAL_NS", "Batcher"]

#: the default batch window: 10 ms, ~90 frames at the full rig rate
BATCH_INTERVAL_NS = 10_000_000

# add_message(topic index, log_time, payload, publish_time)
_Add = Callable[[int, int, bytes, int], None]


class _Frames:
    """The raw frames of the open window (one bus channel)."""

    __slots__ = ("channel", "dlc", "data", "flags", "ids", "t_ns")

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.t_ns: list[int] = []
        self.ids: list[int] = []
        self.dlc: list[int] = []
        self.data: list[bytes] = []
        # rare flags, kept as (frame index, name): most frames have none
        self.flags: list[tuple[int, str]] = []


class Batcher:
    """Collects one window of frames and samples; :meth:`flush` writes it.

    ``specs`` are the signal message types in topic order from ``first_signal_topic``.
    """

    def __init__(self, specs: Sequence[SignalSpec], raw_topic: int, first_signal_topic: int,
                 add: _Add, interval_ns: int = BATCH_INTERVAL_NS) -> None:
        self._raw_topic = raw_topic
        self._add = add
        self._interval = interval_ns
        self._getters: dict[int, Callable[[dict[str, float]], Any]] = {}
        for i, s in enumerate(specs):
            names = s.signals
            # itemgetter of one name returns a scalar, not a 1-tuple
            self._getters[first_signal_topic + i] = itemgetter(*names) if len(names) > 1 \
                else (lambda v, n=names: tuple(v[k] for k in n))
        self._frames: _Frames | None = None
        self._samples: dict[int, list[tuple[int, int, Any]]] = {}
        self._start_ns = 0
        self._end_ns = 0
        self.origin_ns: int | None = None  # the file's first whole second

    def _open(self, t_ns: int) -> None:
        self._start_ns = t_ns
        self._end_ns = t_ns + self._interval
        if self.origin_ns is None:
            self.origin_ns = t_ns - t_ns % 1_000_000_000

    def add_frame(self, msg: can.Message, t_ns: int, channel: str) -> None:
        fr = self._frames
        if fr is not None and (t_ns >= self._end_ns or t_ns < self._start_ns
                               or channel != fr.channel):
            self.flush()
            fr = None
        if fr is None:
            if not self._samples:
                self._open(t_ns)
            fr = self._frames = _Frames(channel)
        k = len(fr.t_ns)
        fr.t_ns.append(t_ns)
        fr.ids.append(msg.arbitration_id)
        data = bytes(msg.data)
        fr.data.append(data)
        fr.dlc.append(can.util.len2dlc(len(data)) if msg.is_fd else
                      (msg.dlc if msg.dlc is not None else len(data)))
        if msg.is_extended_id or not msg.is_rx or msg.is_fd or msg.bitrate_switch or \
                msg.error_state_indicator or msg.is_remote_frame or msg.is_error_frame:
            for name, on in (("IDE", msg.is_extended_id), ("Tx", not msg.is_rx),
                             ("EDL", msg.is_fd), ("BRS", msg.bitrate_switch),
                             ("ESI", msg.error_state_indicator), ("RTR", msg.is_remote_frame),
                             ("ErrorFrame", msg.is_error_frame)):
                if on:
                    fr.flags.append((k, name))

    def add_sample(self, topic: int, sample: DecodedSample) -> None:
        rows = self._samples.get(topic)
        if rows is None:
            if self._frames is None and not self._samples:
                self._open(sample.rx_t_ns)
            rows = self._samples[topic] = []
        rows.append((sample.t_ns, sample.rx_t_ns, self._getters[topic](sample.values)))

    def flush(self) -> None:
        """Write the open window's batches (raw frames first) and start a new window."""
        fr, self._frames = self._frames, None
        samples, self._samples = self._samples, {}
        pub = self._start_ns
        if fr is not None and fr.t_ns:
            flags: dict[str, list[bool]] = {}
            for k, name in fr.flags:
                flags.setdefault(name, [False] * len(fr.t_ns))[k] = True
            t0, payload = encode_raw_batch(fr.t_ns, fr.ids, fr.dlc, fr.data, flags, fr.channel)
            self._add(self._raw_topic, t0, payload, pub)
        origin = self.origin_ns or 0
        for topic, rows in samples.items():
            t = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
            rx = np.fromiter((r[1] for r in rows), dtype=np.int64, count=len(rows))
            vals = np.array([r[2] for r in rows], dtype=np.float64).reshape(len(rows), -1).T
            t0, payload = encode_sample_batch(t, rx, vals, origin)
            self._add(topic, t0, payload, pub)

    @property
    def pending(self) -> bool:
        return self._frames is not None or bool(self._samples)
