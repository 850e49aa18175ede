"""Recording format version 2: protobuf messages (what the recorder writes).

Schemas in :mod:`daq.proto.schemas`, hot-path encoding in :mod:`daq.proto.wire`. Decoding
builds the message classes from the recording's own schema records (a ``FileDescriptorSet``
each), so a file is read with the schema it was written with; decoded signals written by the
recorder take the :class:`~daq.proto.wire.SignalLayout` fast path (one ``struct`` per
sample, or numpy over many in :meth:`SampleDecoder.columns`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import can
import numpy as np

from daq.codec import Codec, CodecEvent, DecodedSample
from daq.errors import DbcError
from daq.proto.batch import (
    RawBatch,
    SampleBatch,
    decode_raw_batch,
    decode_sample_batch,
    signal_fields,
)
from daq.proto.schemas import (
    LOG_SCHEMA_NAME,
    RAW_SCHEMA_NAME,
    SignalSpec,
    descriptor_set,
    log_file,
    message_class,
    raw_file,
    signal_file,
    spec_from_descriptor,
)
from daq.proto.wire import RawEncoder, SignalLayout, encode_event, event_from_fields
from daq.schema import RAW_BATCH_SCHEMA_NAME, Event, RawFrame

__all__ = [
    "LOG_SCHEMA_NAME",
    "RAW_SCHEMA_NAME",
    "EventDecoder",
    "RawBatchDecoder",
    "RawDecoder",
    "RawEncoder",
    "SampleBatchDecoder",
    "SampleDecoder",
    "SampleEncoder",
    "codec_specs",
    "encode_event",
    "event_bytes",
    "log_schema",
    "raw_schema",
    "signal_schema",
]

Item = tuple[int, int, int, bytes]


def raw_schema() -> bytes:
    return descriptor_set(raw_file())


def log_schema() -> bytes:
    return descriptor_set(log_file())


def signal_schema(spec: SignalSpec) -> bytes:
    return descriptor_set(signal_file(spec))


def codec_specs(codec: Codec) -> list[SignalSpec]:
    """One signal message type per DBC message, every signal (the counter too) in DBC order."""
    for i in codec.messages.values():
        if "timestamp" in i.units:
            raise DbcError(f"{codec.dbc_path}: message {i.name} has a signal named 'timestamp',"
                           " the field recording format 2 keeps for the sample time; rename it")
    return [SignalSpec(i.name, tuple(i.units), tuple(i.units.values()))
            for i in codec.messages.values()]


def units_metadata(spec: SignalSpec) -> dict[str, str]:
    """Channel metadata of a signal channel: ``units`` = JSON {signal: unit} (protobuf
    descriptors have no place for units; viewers show channel metadata)."""
    return {"units": json.dumps(dict(zip(spec.signals, spec.units, strict=True)))}


def event_bytes(ev: CodecEvent | Event) -> bytes:
    return encode_event(ev.t_ns, ev.kind, ev.source, ev.detail, ev.data)


class SampleEncoder:
    """Protobuf of one decoded sample: log_time = sample time, publish_time = receive time."""

    def __init__(self, specs: Sequence[SignalSpec], first_topic: int) -> None:
        self._by_name = {s.message: (first_topic + i, SignalLayout(s))
                         for i, s in enumerate(specs)}

    def encode(self, s: DecodedSample) -> Item:
        topic, layout = self._by_name[s.message]
        return (topic, s.t_ns, s.rx_t_ns, layout.encode(s.values, s.t_ns))


# ----------------------------------------------------------------------------- decoding
class RawDecoder:
    """``rigtwin.CanDataFrame`` payloads with the class of the file's schema."""

    def __init__(self, schema_data: bytes) -> None:
        self._cls = message_class(RAW_SCHEMA_NAME, schema_data)

    def _parse(self, payload: bytes) -> Any:
        m = self._cls.FromString(payload)
        ts = m.timestamp
        return m, ts.seconds * 1_000_000_000 + ts.nanos

    def frame(self, payload: bytes) -> RawFrame:
        m, t_ns = self._parse(payload)
        return RawFrame(t_ns, m.ID, m.DataBytes, m.IDE, m.BusChannel, m.DLC, m.Dir == 0,
                        m.EDL, m.BRS, m.ESI, m.RTR, m.ErrorFrame)

    def bus_frame(self, payload: bytes) -> tuple[int, can.Message]:
        m, t_ns = self._parse(payload)
        return t_ns, can.Message(
            arbitration_id=m.ID, data=m.DataBytes, is_extended_id=m.IDE, dlc=m.DLC,
            is_fd=m.EDL, bitrate_switch=m.BRS, error_state_indicator=m.ESI,
            is_remote_frame=m.RTR, is_error_frame=m.ErrorFrame, is_rx=m.Dir == 0, check=False)


class EventDecoder:
    """``foxglove.Log`` payloads back to :class:`Event` (see :func:`daq.proto.wire.event_fields`).

    A log message from another writer (no JSON in ``file``) becomes a ``note`` event."""

    def __init__(self, schema_data: bytes) -> None:
        self._cls = message_class(LOG_SCHEMA_NAME, schema_data)

    def event(self, payload: bytes) -> Event:
        m = self._cls.FromString(payload)
        t_ns = m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos
        if not m.file.startswith("{"):
            return Event(t_ns, "note", m.name, m.message)
        kind, source, detail, data = event_from_fields(m.message, m.name, m.file)
        return Event(t_ns, kind, source, detail, data)


class SampleDecoder:
    """``rigtwin.signals.<MESSAGE>`` payloads: the recorder's fixed layout by ``struct``, any
    other writer's by the file's schema."""

    def __init__(self, message: str, schema_name: str, schema_data: bytes) -> None:
        self.message = message
        self.spec = spec_from_descriptor(schema_name, schema_data)
        self._cls = message_class(schema_name, schema_data)
        self.layout = SignalLayout(self.spec)
        self.counter_index = self.spec.signals.index("counter") \
            if "counter" in self.spec.signals else None

    def values(self, payload: bytes) -> tuple[float, ...]:
        v = self.layout.unpack(payload)
        if v is None:
            m = self._cls.FromString(payload)
            v = tuple(getattr(m, s) for s in self.spec.signals)
        return v

    def sample(self, log_ns: int, pub_ns: int, payload: bytes) -> DecodedSample:
        v = self.values(payload)
        ci = self.counter_index
        return DecodedSample(self.message, log_ns, pub_ns, None if ci is None else int(v[ci]),
                             dict(zip(self.spec.signals, v, strict=True)))

    def columns(self, payloads: Sequence[bytes]) -> np.ndarray:
        """Signals of many samples at once, shape (n_signals, n_samples), float64."""
        size = self.layout.size
        if payloads and all(len(p) >= size for p in payloads):
            flat = b"".join([p[:size] for p in payloads])
            rec = np.frombuffer(flat, dtype=layout_dtype(self.layout))
            tags = np.array(self.layout.tags)
            got = np.stack([rec[f"t{i}"] for i in range(len(tags))]) if len(tags) else \
                np.zeros((0, len(payloads)))
            if len(tags) == 0 or bool((got == tags[:, None]).all()):
                return np.stack([rec[f"v{i}"] for i in range(len(tags))]) if len(tags) \
                    else np.zeros((0, len(payloads)))
        out = np.empty((len(self.spec.signals), len(payloads)))
        for j, p in enumerate(payloads):
            out[:, j] = self.values(p)
        return out


def layout_dtype(layout: SignalLayout) -> np.dtype[Any]:
    """numpy record of the fixed prefix: ``t0, v0, t1, v1, ...`` (tag, double)."""
    fields: list[tuple[str, str]] = []
    for i, t in enumerate(layout.tags):
        fields += [(f"t{i}", "u1" if t < 0x100 else "<u2"), (f"v{i}", "<f8")]
    return np.dtype(fields)


# ----------------------------------------------------------------------------- batched layout
class RawBatchDecoder:
    """``rigtwin.CanDataFrameBatch`` payloads (the batched layout): many frames each."""

    def __init__(self, schema_data: bytes) -> None:
        message_class(RAW_BATCH_SCHEMA_NAME, schema_data)  # a schema protobuf can build

    def times(self, payload: bytes) -> np.ndarray:
        return decode_raw_batch(payload).t_ns

    def frames(self, payload: bytes) -> list[RawFrame]:
        b = decode_raw_batch(payload)
        return [RawFrame(t, i, d, ide, b.channel, dlc, not tx, fd, brs, esi, rtr, err)
                for t, i, d, dlc, ide, tx, fd, brs, esi, rtr, err in _rows(b)]

    def bus_frames(self, payload: bytes) -> list[tuple[int, can.Message]]:
        return [(t, can.Message(arbitration_id=i, data=d, is_extended_id=ide, dlc=dlc,
                                is_fd=fd, bitrate_switch=brs, error_state_indicator=esi,
                                is_remote_frame=rtr, is_error_frame=err, is_rx=not tx,
                                check=False))
                for t, i, d, dlc, ide, tx, fd, brs, esi, rtr, err in _rows(decode_raw_batch(
                    payload))]


def _rows(b: RawBatch) -> zip[tuple[Any, ...]]:
    ends = np.cumsum(b.lengths).tolist()
    data = b.data
    chunks = [data[e - n:e] for e, n in zip(ends, b.lengths.tolist(), strict=True)]
    f = b.flags
    return zip(b.t_ns.tolist(), b.ids.tolist(), chunks, b.dlc.tolist(), f["IDE"].tolist(),
               f["Tx"].tolist(), f["EDL"].tolist(), f["BRS"].tolist(), f["ESI"].tolist(),
               f["RTR"].tolist(), f["ErrorFrame"].tolist(), strict=True)


class SampleBatchDecoder:
    """``rigtwin.signalbatch.<MESSAGE>`` payloads (the batched layout): many samples each."""

    def __init__(self, message: str, schema_name: str, schema_data: bytes) -> None:
        self.message = message
        self.spec, self.numbers = signal_fields(schema_name, schema_data)
        self.counter_index = self.spec.signals.index("counter") \
            if "counter" in self.spec.signals else None

    def batch(self, payload: bytes) -> SampleBatch:
        return decode_sample_batch(payload, self.numbers)

    def samples(self, payload: bytes) -> list[DecodedSample]:
        b = self.batch(payload)
        ci = self.counter_index
        names = self.spec.signals
        msg = self.message
        return [DecodedSample(msg, t, rx, None if ci is None else int(v[ci]),
                              dict(zip(names, v, strict=True)))
                for t, rx, v in zip(b.t_ns.tolist(), b.rx_t_ns.tolist(),
                                    b.values.T.tolist(), strict=True)]
