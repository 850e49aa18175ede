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

from collections.abc import Callable, Mapping, Sequence
from operator import itemgetter
from typing import Any

import can
import numpy as np

from daq.batchcodec import MessageDecoder
from daq.codec import DecodedSample
from daq.proto.batch import encode_raw_batch, encode_sample_batch
from daq.proto.schemas import SignalSpec

__all__ = ["BATCH_INTERVAL_NS", "Batcher"]

#: the default batch window: 50 ms, ~200 frames at the rig's rate (450 on a full bus). Most
#: of a window's cost is per message (numpy calls, one record), so the window sets the
#: recorder CPU and the read speed: bench/recording_format.py measured 10 / 20 / 50 ms at
#: 16.8 / 15.2 / 12.1 % of a core at 9,000 frames/s and 6.7 / 9.6 / 13.2 M values/s read.
#: A crash loses the open window with the open chunk (0.5 s): 50 ms adds little to that.
BATCH_INTERVAL_NS = 50_000_000

# add_message(topic index, log_time, payload, publish_time)
_Add = Callable[[int, int, bytes, int], None]


class _Frames:
    """The raw frames of the open window (one bus channel), as received."""

    __slots__ = ("channel", "msgs", "t_ns")

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.t_ns: list[int] = []
        self.msgs: list[can.Message] = []


_FLAG_ATTRS = (("IDE", "is_extended_id"), ("EDL", "is_fd"), ("BRS", "bitrate_switch"),
               ("ESI", "error_state_indicator"), ("RTR", "is_remote_frame"),
               ("ErrorFrame", "is_error_frame"))


def _one_getter(names: tuple[str, ...]) -> Callable[[dict[str, float]], Any]:
    return lambda v: tuple(v[k] for k in names)


class Batcher:
    """Collects one window of frames and samples; :meth:`flush` writes it.

    ``specs`` are the signal message types in topic order from ``first_signal_topic``.
    """

    def __init__(self, specs: Sequence[SignalSpec], raw_topic: int, first_signal_topic: int,
                 add: _Add, interval_ns: int = BATCH_INTERVAL_NS,
                 decoders: Mapping[str, MessageDecoder | None] | None = None) -> None:
        self._raw_topic = raw_topic
        # per topic: decode the window's payloads at once (daq.batchcodec), else the values
        self._decoders = {first_signal_topic + i: (decoders or {}).get(s.message)
                          for i, s in enumerate(specs)}
        self._add = add
        self._interval = interval_ns
        self._getters: dict[int, Callable[[dict[str, float]], Any]] = {}
        for i, s in enumerate(specs):
            # itemgetter of one name returns a scalar, not a 1-tuple
            self._getters[first_signal_topic + i] = itemgetter(*s.signals) \
                if len(s.signals) > 1 else _one_getter(s.signals)
        self._frames: _Frames | None = None
        self._samples: dict[int, list[tuple[int, int, DecodedSample, bytes | None]]] = {}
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
        if fr is None or t_ns >= self._end_ns or t_ns < self._start_ns or \
                channel != fr.channel:
            if fr is not None:
                self.flush()
            if not self._samples:
                self._open(t_ns)
            fr = self._frames = _Frames(channel)
        fr.t_ns.append(t_ns)
        fr.msgs.append(msg)

    def add_sample(self, topic: int, sample: DecodedSample, data: bytes | None = None) -> None:
        """A decoded sample and its frame's payload (``data``: the values are decoded from
        it at the flush, and ``sample.values`` may hold only the counter; None: they are
        taken from ``sample.values``)."""
        rows = self._samples.get(topic)
        if rows is None:
            if self._frames is None and not self._samples:
                self._open(sample.rx_t_ns)
            rows = self._samples[topic] = []
        rows.append((sample.t_ns, sample.rx_t_ns, sample, data))

    def flush(self) -> None:
        """Write the open window's batches (raw frames first) and start a new window."""
        fr, self._frames = self._frames, None
        samples, self._samples = self._samples, {}
        pub = self._start_ns
        if fr is not None and fr.t_ns:
            msgs = fr.msgs
            lengths = [len(m.data) for m in msgs]
            flags: dict[str, Sequence[bool]] = {}
            # one pass for the rare flags; most windows have none
            if any(m.is_extended_id or m.is_fd or m.is_remote_frame or m.is_error_frame or
                   m.bitrate_switch or m.error_state_indicator or not m.is_rx for m in msgs):
                flags = {name: got for name, attr in _FLAG_ATTRS
                         if any(got := [getattr(m, attr) for m in msgs])}
                if not all(rx := [m.is_rx for m in msgs]):
                    flags["Tx"] = [not r for r in rx]
            dlc = [m.dlc for m in msgs] if "EDL" not in flags else \
                [can.util.len2dlc(n) if m.is_fd else m.dlc for m, n in zip(msgs, lengths,
                                                                            strict=True)]
            t0, payload = encode_raw_batch(fr.t_ns, [m.arbitration_id for m in msgs], dlc,
                                           lengths, b"".join([m.data for m in msgs]), flags,
                                           fr.channel)
            self._add(self._raw_topic, t0, payload, pub)
        origin = self.origin_ns or 0
        # topic order, not first arrival: samples of two messages received at the same ns
        # (never on one real bus) come back in the same order wherever the window was cut
        for topic, rows in sorted(samples.items()):
            t_ns = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
            rx_ns = np.fromiter((r[1] for r in rows), dtype=np.int64, count=len(rows))
            dec = self._decoders.get(topic)
            payloads = [r[3] for r in rows]
            if dec is not None and all(p is not None for p in payloads):
                vals = dec.decode_bytes(payloads)  # type: ignore[arg-type]
            else:
                get = self._getters[topic]
                vals = np.array([get(r[2].values) for r in rows],
                                dtype=np.float64).reshape(len(rows), -1).T
            t0, payload = encode_sample_batch(t_ns, rx_ns, vals, origin)
            self._add(topic, t0, payload, pub)

    @property
    def pending(self) -> bool:
        return self._frames is not None or bool(self._samples)
