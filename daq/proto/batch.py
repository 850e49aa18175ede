"""The ``batched`` layout of format 2: many frames or samples per MCAP message, as parallel
packed arrays (schemas, numpy wire encoding and decoding).

``rigtwin.CanDataFrameBatch`` (``/can/raw``) holds the ASAM CAN_DataFrame fields of every
frame received in one batch window (50 ms by default), in receive order;
``rigtwin.signalbatch.<MESSAGE>`` (``/signals/<MESSAGE>``) holds the samples of one DBC
message decoded in that window: a time array and one packed ``double`` array per signal.
Per message: a tag and a length per array instead of per value, and one MCAP record and
message index entry (16 + 31 bytes) per batch instead of per frame, which is what makes the
layout small and cheap to write.

Times: ``timestamp`` is the batch's earliest time. Raw frames carry exact receive times as
``t_offset_ns`` from it. A signal batch carries ``t_s``, seconds since ``origin`` (the file's
first second, the same in every batch of a file), so Foxglove's XY plot draws it against any
signal array per sample; ``origin`` + ``round(t_s * 1e9)`` is the exact ns sample time for
files shorter than ~17 days (the double then resolves better than 0.5 ns), and
``rx_delay_ns`` (receive minus sample time) gives the receive time. A flag array
(``IDE``, ``EDL`` ...) that is false for every frame of the batch is left empty: a reader
treats an empty flag array as all false.

Field numbers are part of the format: never renumber.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2

from daq.proto.schemas import SignalSpec, _field, _ts_dep, frame_message_file, message_class
from daq.proto.wire import TimestampEncoder, tag, varint
from daq.schema import SIGNAL_BATCH_SCHEMA_PREFIX

__all__ = ["RAW_BATCH_FIELDS", "SIGNAL_FIRST_FIELD", "RawBatch", "SampleBatch",
           "decode_raw_batch", "decode_sample_batch", "encode_raw_batch",
           "encode_sample_batch", "raw_batch_file", "sample_batch_file", "signal_fields"]

_F = descriptor_pb2.FieldDescriptorProto
_TS = ".google.protobuf.Timestamp"
_NS = 1_000_000_000

#: (name, number, type) of the repeated fields of rigtwin.CanDataFrameBatch
RAW_BATCH_FIELDS: tuple[tuple[str, int, int], ...] = (
    ("t_offset_ns", 3, _F.TYPE_FIXED32),
    ("ID", 4, _F.TYPE_UINT32),
    ("IDE", 5, _F.TYPE_BOOL),
    ("DLC", 6, _F.TYPE_UINT32),
    ("DataLength", 7, _F.TYPE_UINT32),
    ("Dir", 9, _F.TYPE_ENUM),
    ("EDL", 10, _F.TYPE_BOOL),
    ("BRS", 11, _F.TYPE_BOOL),
    ("ESI", 12, _F.TYPE_BOOL),
    ("RTR", 13, _F.TYPE_BOOL),
    ("ErrorFrame", 14, _F.TYPE_BOOL),
)
_FLAGS = ("IDE", "EDL", "BRS", "ESI", "RTR", "ErrorFrame")
_NUM = {name: number for name, number, _ in RAW_BATCH_FIELDS}
#: field 8 (bytes): the data of every frame, concatenated; DataLength splits it
DATA_FIELD = 8
#: signal batches: 1 timestamp, 2 t_s, 3 origin, 4 rx_delay_ns, then one array per signal
SIGNAL_FIRST_FIELD = 5


def raw_batch_file() -> descriptor_pb2.FileDescriptorProto:
    fdp, m = frame_message_file("CanDataFrameBatch")
    _field(m, "timestamp", 1, _F.TYPE_MESSAGE, _TS)
    _field(m, "BusChannel", 2, _F.TYPE_STRING)
    for name, number, ftype in RAW_BATCH_FIELDS:
        f = m.field.add(name=name, number=number, type=ftype, label=_F.LABEL_REPEATED)
        if ftype == _F.TYPE_ENUM:
            f.type_name = ".rigtwin.CanDataFrameBatch.Direction"
    _field(m, "DataBytes", DATA_FIELD, _F.TYPE_BYTES)
    return fdp


def sample_batch_file(spec: SignalSpec) -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"rigtwin/signalbatch/{spec.message}.proto",
        package=SIGNAL_BATCH_SCHEMA_PREFIX.rstrip("."), syntax="proto3")
    _ts_dep(fdp)
    m = fdp.message_type.add(name=spec.message)
    _field(m, "timestamp", 1, _F.TYPE_MESSAGE, _TS)
    m.field.add(name="t_s", number=2, type=_F.TYPE_DOUBLE, label=_F.LABEL_REPEATED)
    _field(m, "origin", 3, _F.TYPE_MESSAGE, _TS)
    m.field.add(name="rx_delay_ns", number=4, type=_F.TYPE_SFIXED64, label=_F.LABEL_REPEATED)
    for i, name in enumerate(spec.signals):
        m.field.add(name=name, number=SIGNAL_FIRST_FIELD + i, type=_F.TYPE_DOUBLE,
                    label=_F.LABEL_REPEATED)
    return fdp


def signal_fields(schema_name: str, fds_bytes: bytes) -> tuple[SignalSpec, tuple[int, ...]]:
    """The signals of a signal-batch schema and their field numbers (repeated doubles from
    field 5, by number)."""
    desc = message_class(schema_name, fds_bytes).DESCRIPTOR
    fields = sorted((f for f in desc.fields if f.type == _F.TYPE_DOUBLE
                     and f.number >= SIGNAL_FIRST_FIELD), key=lambda f: f.number)
    spec = SignalSpec(schema_name.rsplit(".", 1)[-1], tuple(f.name for f in fields),
                      ("",) * len(fields))
    return spec, tuple(f.number for f in fields)


# ----------------------------------------------------------------------------- varints
def pack_varints(values: np.ndarray) -> bytes:
    """Protobuf varints of unsigned 64-bit ``values``, concatenated (a packed field's body)."""
    v = np.asarray(values, dtype=np.uint64)
    if v.size == 0:
        return b""
    nbytes = np.ones(v.size, dtype=np.int64)
    rest = v >> np.uint64(7)
    while bool(rest.any()):
        nbytes += rest > 0
        rest >>= np.uint64(7)
    ends = np.cumsum(nbytes)
    starts = ends - nbytes
    out = np.empty(int(ends[-1]), dtype=np.uint8)
    for k in range(int(nbytes.max())):
        sel = nbytes > k
        byte = ((v[sel] >> np.uint64(7 * k)) & np.uint64(0x7F)).astype(np.uint8)
        out[starts[sel] + k] = byte | ((nbytes[sel] > k + 1).astype(np.uint8) << 7)
    return out.tobytes()


_VARINT_CACHE: dict[int, bytes] = {}


def small_varints(values: Sequence[int]) -> bytes:
    """:func:`pack_varints` for the few distinct small values of ids and lengths (faster than
    numpy for the ~100 values of a batch): one byte each below 128, else cached."""
    if not values:
        return b""
    if max(values) < 0x80:
        return bytes(values)
    cache = _VARINT_CACHE
    out = []
    for v in values:
        b = cache.get(v)
        if b is None:
            b = cache[v] = varint(v)
        out.append(b)
    return b"".join(out)


def unpack_varints(body: bytes | memoryview) -> np.ndarray:
    """The unsigned values of a packed varint field's body (uint64)."""
    b = np.frombuffer(body, dtype=np.uint8)
    if b.size == 0:
        return np.zeros(0, dtype=np.uint64)
    ends = np.flatnonzero(b < 0x80)
    if ends.size == 0 or ends[-1] != b.size - 1:
        raise ValueError("packed varint field cut short")
    starts = np.empty_like(ends)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    lens = ends - starts + 1
    if int(lens.max()) > 10:
        raise ValueError("varint longer than 10 bytes")
    out = np.zeros(ends.size, dtype=np.uint64)
    for k in range(int(lens.max())):
        sel = lens > k
        out[sel] |= (b[starts[sel] + k] & 0x7F).astype(np.uint64) << np.uint64(7 * k)
    return out


_LEN_TAGS = [tag(n, 2) for n in range(64)]  # length-delimited field tags, by number
_TS_ENC = TimestampEncoder()  # caches the seconds field: batches of a second share it


def _packed(number: int, body: bytes) -> bytes:
    n = len(body)
    if not n:
        return b""
    t = _LEN_TAGS[number] if number < 64 else tag(number, 2)
    return t + (bytes((n,)) if n < 0x80 else varint(n)) + body


def _timestamp(number: int, t_ns: int) -> bytes:
    body = _TS_ENC.body(t_ns)
    return _LEN_TAGS[number] + bytes((len(body),)) + body


# ----------------------------------------------------------------------------- wire reading
def _varint_at(buf: bytes | memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint longer than 10 bytes")


def split_fields(payload: bytes) -> dict[int, list[tuple[int, Any]]]:
    """``{field number: [(wire type, value), ...]}`` of a protobuf message: a varint as int,
    fixed64/fixed32 and length-delimited as bytes (any field order, packed or not)."""
    out: dict[int, list[tuple[int, Any]]] = {}
    mv = memoryview(payload)
    pos, end = 0, len(payload)
    while pos < end:
        key, pos = _varint_at(mv, pos)
        wt = key & 7
        val: Any
        if wt == 0:
            val, pos = _varint_at(mv, pos)
        elif wt == 1:
            val, pos = mv[pos:pos + 8], pos + 8
        elif wt == 2:
            n, pos = _varint_at(mv, pos)
            val, pos = mv[pos:pos + n], pos + n
        elif wt == 5:
            val, pos = mv[pos:pos + 4], pos + 4
        else:
            raise ValueError(f"wire type {wt} of field {key >> 3} is not supported")
        if pos > end:
            raise ValueError(f"field {key >> 3} runs past the end of the message")
        out.setdefault(key >> 3, []).append((wt, val))
    return out


def spans(payload: bytes) -> dict[int, tuple[int, int]] | None:
    """``{field number: (offset, length)}`` of a message made of length-delimited fields
    only, each once (what the batched writer emits): one tight loop, no objects. None for
    anything else (a varint or fixed field, a repeat): :func:`split_fields` then."""
    out: dict[int, tuple[int, int]] = {}
    pos, end = 0, len(payload)
    while pos < end:
        key = payload[pos]
        pos += 1
        if key & 0x80:  # field number >= 16: a two-byte tag
            if pos >= end:
                return None
            b = payload[pos]
            pos += 1
            if b & 0x80:
                return None
            key = (key & 0x7F) | (b << 7)
        if key & 7 != 2:
            return None
        n = shift = 0
        while True:
            if pos >= end:
                return None
            b = payload[pos]
            pos += 1
            n |= (b & 0x7F) << shift
            if b < 0x80:
                break
            shift += 7
        number = key >> 3
        if number in out or pos + n > end:
            return None
        out[number] = (pos, n)
        pos += n
    return out


def span_ts_ns(payload: bytes, span: tuple[int, int] | None) -> int:
    """The ns of a Timestamp field at ``span`` (see :func:`spans`)."""
    if span is None:
        return 0
    sub = split_fields(payload[span[0]:span[0] + span[1]])
    sec = sub.get(1, [(0, 0)])[-1][1]
    if sec >= 1 << 63:
        sec -= 1 << 64
    return int(sec) * _NS + int(sub.get(2, [(0, 0)])[-1][1])


def _uints(fields: dict[int, list[tuple[int, Any]]], number: int) -> np.ndarray:
    parts = []
    for wt, val in fields.get(number, ()):
        parts.append(unpack_varints(val) if wt == 2 else np.array([val], dtype=np.uint64))
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.uint64)


def _fixed(fields: dict[int, list[tuple[int, Any]]], number: int, dtype: str) -> np.ndarray:
    """A packed (or not) fixed-size field: fixed32 ``<u4``, sfixed64 ``<i8``, double ``<f8``."""
    parts = [np.frombuffer(val, dtype=dtype) for _wt, val in fields.get(number, ())]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)


def _doubles(fields: dict[int, list[tuple[int, Any]]], number: int) -> np.ndarray:
    parts = [np.frombuffer(val, dtype="<f8") for _wt, val in fields.get(number, ())]
    return np.concatenate(parts).astype(float) if parts else np.zeros(0)


def _ts_ns(fields: dict[int, list[tuple[int, Any]]], number: int) -> int:
    got = fields.get(number)
    if not got:
        return 0
    sub = split_fields(bytes(got[-1][1]))
    sec = sub.get(1, [(0, 0)])[-1][1]
    if sec >= 1 << 63:
        sec -= 1 << 64
    return int(sec) * _NS + int(sub.get(2, [(0, 0)])[-1][1])


def _string(fields: dict[int, list[tuple[int, Any]]], number: int) -> str:
    got = fields.get(number)
    return bytes(got[-1][1]).decode() if got else ""


# ----------------------------------------------------------------------------- raw frames
@dataclass(frozen=True)
class RawBatch:
    """The frames of one raw batch as arrays, shape (n,), in receive order."""

    t_ns: np.ndarray  # int64
    ids: np.ndarray  # uint32
    dlc: np.ndarray  # int64
    lengths: np.ndarray  # int64
    data: bytes  # every frame's data, concatenated
    flags: dict[str, np.ndarray]  # IDE, EDL, BRS, ESI, RTR, ErrorFrame, Tx: bool (n,)
    channel: str

    def __len__(self) -> int:
        return int(self.t_ns.size)


def encode_raw_batch(t_ns: Sequence[int], ids: Sequence[int], dlc: Sequence[int],
                     lengths: Sequence[int], blob: bytes, flags: Mapping[str, Sequence[bool]],
                     channel: str) -> tuple[int, bytes]:
    """``(earliest time, bytes)`` of one ``rigtwin.CanDataFrameBatch``: frame ``k`` has
    ``lengths[k]`` bytes of ``blob`` (the data of all, concatenated); ``flags`` maps the names
    of :data:`_FLAGS` and ``Tx`` (for Dir) to one bool per frame (missing: all false)."""
    t0 = min(t_ns)
    offsets = np.asarray(t_ns, dtype=np.int64) - t0
    if offsets.size and int(offsets.max()) >= 1 << 32:
        raise ValueError("raw frame batch spans more than 4.29 s (t_offset_ns is fixed32)")
    out = [_timestamp(1, t0)]
    if channel:
        raw = channel.encode()
        out.append(b"\x12" + varint(len(raw)) + raw)
    out += [_packed(3, offsets.astype("<u4").tobytes()),
            _packed(4, small_varints(ids)),
            _packed(6, small_varints(dlc)),
            _packed(7, small_varints(lengths))]
    for name in (*_FLAGS, "Tx"):
        f = flags.get(name)
        if f is not None and any(f):
            body = np.asarray(f, dtype=np.uint8).tobytes()  # a bool varint is one byte
            out.append(_packed(_NUM["Dir" if name == "Tx" else name], body))
    if len(blob) != sum(lengths):
        raise ValueError(f"raw frame batch: {len(blob)} data bytes, lengths say {sum(lengths)}")
    if blob:
        out.append(tag(DATA_FIELD, 2) + varint(len(blob)) + blob)
    return t0, b"".join(out)


def decode_raw_batch(payload: bytes) -> RawBatch:
    """A ``rigtwin.CanDataFrameBatch`` back as arrays (ValueError when the arrays disagree)."""
    fields = split_fields(payload)
    t0 = _ts_ns(fields, 1)
    t = _fixed(fields, 3, "<u4").astype(np.int64) + t0
    n = t.size
    ids = _uints(fields, 4).astype(np.uint32)
    dlc = _uints(fields, 6).astype(np.int64)
    lengths = _uints(fields, 7).astype(np.int64)
    data = b"".join(bytes(v) for _wt, v in fields.get(DATA_FIELD, ()))
    flags: dict[str, np.ndarray] = {}
    for name in (*_FLAGS, "Tx"):
        f = _uints(fields, _NUM["Dir" if name == "Tx" else name])
        flags[name] = f.astype(bool) if f.size else np.zeros(n, dtype=bool)
    if ids.size != n or dlc.size != n or lengths.size != n or \
            any(f.size != n for f in flags.values()) or int(lengths.sum()) != len(data):
        raise ValueError(f"raw frame batch: arrays of different lengths ({n} times, "
                         f"{ids.size} ids, {lengths.size} lengths, {len(data)} data bytes)")
    return RawBatch(t, ids, dlc, lengths, data, flags, _string(fields, 2))


# ----------------------------------------------------------------------------- signals
@dataclass(frozen=True)
class SampleBatch:
    """The samples of one signal batch: ``values`` shape (n_signals, n), times (n,)."""

    t_ns: np.ndarray  # int64, sample times
    rx_t_ns: np.ndarray  # int64, receive times
    values: np.ndarray  # float64


def encode_sample_batch(t_ns: np.ndarray, rx_t_ns: np.ndarray, values: np.ndarray,
                        origin_ns: int) -> tuple[int, bytes]:
    """``(earliest sample time, bytes)`` of one ``rigtwin.signalbatch.<MESSAGE>``;
    ``values`` shape (n_signals, n) in the schema's signal order."""
    t = np.asarray(t_ns, dtype=np.int64)
    t0 = int(t.min())
    # exact: int64 -> float64 is exact below 2**53 ns and the division is correctly rounded
    t_s = (t - origin_ns).astype(np.float64) / 1e9
    out = [_timestamp(1, t0), _packed(2, t_s.astype("<f8").tobytes()), _timestamp(3, origin_ns),
           _packed(4, (np.asarray(rx_t_ns, dtype=np.int64) - t).astype("<i8").tobytes())]
    vals = np.ascontiguousarray(values, dtype="<f8")
    flat, step = vals.tobytes(), 8 * vals.shape[1]  # one copy, then a slice per signal
    for i in range(vals.shape[0]):
        out.append(_packed(SIGNAL_FIRST_FIELD + i, flat[i * step:(i + 1) * step]))
    return t0, b"".join(out)


def decode_sample_batch(payload: bytes, numbers: Sequence[int]) -> SampleBatch:
    """A signal batch back as arrays; ``numbers`` are the signal field numbers (schema)."""
    fields = split_fields(payload)
    origin = _ts_ns(fields, 3)
    t_s = _doubles(fields, 2)
    t = origin + np.rint(t_s * 1e9).astype(np.int64)
    n = t.size
    rx = _fixed(fields, 4, "<i8").astype(np.int64)
    if rx.size != n:
        raise ValueError(f"signal batch: {n} times but {rx.size} receive delays")
    vals = np.empty((len(numbers), n))
    for i, num in enumerate(numbers):
        row = _doubles(fields, num)
        if row.size != n:  # an absent array is an empty one (proto3): a cut message
            raise ValueError(f"signal batch: field {num} has {row.size} values for {n} times")
        vals[i] = row
    return SampleBatch(t, rx + t, vals)
