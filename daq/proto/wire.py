"""Hand-written protobuf wire encoding of the v2 messages, for the recorder's hot path.

Building a upb message object per frame costs as much as the JSON encoding did, so the bytes
are put together here from cached prefixes and ``struct``. The output is plain proto3 wire
format that any protobuf reader parses with the schemas of :mod:`daq.proto.schemas` (tested
against the ``protobuf`` package's parser). Reading uses upb (:mod:`daq.mcapv2`).

A signal message is written with its doubles first, every signal (zeros too) at a fixed
offset, then the timestamp: a reader unpacks the doubles with one ``struct`` (or numpy) layout
and checks the tags in the same pass (:class:`SignalLayout`). Field order on the wire is free
in protobuf; parsers accept any order.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Mapping
from typing import Any

import can

from daq.proto.schemas import LOG_LEVELS, SignalSpec

_BYTE = [bytes((i,)) for i in range(256)]
_NS = 1_000_000_000


def varint(n: int) -> bytes:
    """Unsigned LEB128 (protobuf varint) of ``n >= 0``."""
    if n < 0x80:
        return _BYTE[n]
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _nanos(ns: int) -> bytes:
    """Field 2 (nanos) of a Timestamp, inline for the common sizes; empty when 0 (proto3)."""
    if ns >= 1 << 28:
        return bytes((0x10, ns & 127 | 128, ns >> 7 & 127 | 128, ns >> 14 & 127 | 128,
                      ns >> 21 & 127 | 128, ns >> 28))
    return b"\x10" + varint(ns) if ns else b""


class TimestampEncoder:
    """``google.protobuf.Timestamp`` bodies with the seconds field cached (it changes once a
    second); nanos is always in [0, 1e9), also before 1970 (floor division)."""

    __slots__ = ("_sec", "_sec_bytes")

    def __init__(self) -> None:
        self._sec = 0
        self._sec_bytes = b""

    def body(self, t_ns: int) -> bytes:
        s, ns = divmod(t_ns, _NS)
        if s != self._sec:
            self._sec = s
            self._sec_bytes = b"\x08" + varint(s & 0xFFFFFFFFFFFFFFFF)
        return self._sec_bytes + _nanos(ns)

    def field(self, t_ns: int, tag: bytes = b"\x0a") -> bytes:
        """The Timestamp as a length-delimited field (``tag``: field 1 by default)."""
        b = self.body(t_ns)
        return tag + _BYTE[len(b)] + b


def tag(number: int, wire_type: int) -> bytes:
    return varint((number << 3) | wire_type)


class RawEncoder:
    """``rigtwin.CanDataFrame`` bytes of a python-can message, as ``raw_frame_json`` did."""

    def __init__(self) -> None:
        self._ts = TimestampEncoder()
        self._chan: dict[str, bytes] = {}
        self._ids: dict[int, bytes] = {}

    def encode(self, msg: can.Message, t_ns: int, channel: str) -> bytes:
        chan = self._chan.get(channel)
        if chan is None:
            raw = channel.encode()
            chan = self._chan[channel] = b"\x12" + varint(len(raw)) + raw if raw else b""
        fid = self._ids.get(msg.arbitration_id)
        if fid is None:
            fid = self._ids[msg.arbitration_id] = \
                b"\x18" + varint(msg.arbitration_id) if msg.arbitration_id else b""
        data = bytes(msg.data)
        n = len(data)
        fd = msg.is_fd
        dlc = can.util.len2dlc(n) if fd else (msg.dlc if msg.dlc is not None else n)
        ts = self._ts.body(t_ns)
        out = b"\x0a" + _BYTE[len(ts)] + ts + chan + fid
        if msg.is_extended_id:
            out += b"\x20\x01"
        if dlc:
            out += b"\x28" + varint(dlc)
        if n:
            out += b"\x30" + _BYTE[n] + b"\x3a" + _BYTE[n] + data
        if not msg.is_rx or fd or msg.bitrate_switch or msg.error_state_indicator or \
                msg.is_remote_frame or msg.is_error_frame:
            out += (b"\x40\x01" * (not msg.is_rx) + b"\x48\x01" * fd
                    + b"\x50\x01" * msg.bitrate_switch
                    + b"\x58\x01" * msg.error_state_indicator
                    + b"\x60\x01" * msg.is_remote_frame + b"\x68\x01" * msg.is_error_frame)
        return out


class SignalLayout:
    """The fixed prefix of a signal message as written here: per signal a tag and a
    little-endian double (field numbers 2, 3, ... in DBC order). ``struct_`` unpacks
    ``(tag, value, tag, value, ...)``; ``tags`` are what the tag slots must hold."""

    def __init__(self, spec: SignalSpec) -> None:
        self.spec = spec
        fmt = "<"
        tags: list[int] = []
        for i in range(len(spec.signals)):
            t = tag(i + 2, 1)
            fmt += "Bd" if len(t) == 1 else "Hd"  # field numbers >= 16 take two tag bytes
            tags.append(int.from_bytes(t, "little"))
        self.struct_ = struct.Struct(fmt)
        self.size = self.struct_.size
        self.tags = tuple(tags)
        self._ts = TimestampEncoder()
        # one generated call per message type: pack(tag0, v[name0], tag1, v[name1], ...);
        # interleaving tags and values in Python per sample costs three times as much
        args = ", ".join(f"{t}, v[{n!r}]" for t, n in zip(tags, spec.signals, strict=True))
        self._pack: Callable[[Mapping[str, float]], bytes] = eval(  # names are DBC identifiers
            f"lambda v: pack({args})", {"pack": self.struct_.pack})

    def encode(self, values: Mapping[str, float], t_ns: int) -> bytes:
        """Bytes of one sample; ``values`` holds every signal of the message (KeyError else)."""
        return self._pack(values) + self._ts.field(t_ns)

    def unpack(self, payload: bytes) -> tuple[float, ...] | None:
        """The doubles of a payload written by :meth:`encode`; None when the prefix does not
        match (another writer's field order, omitted zeros): parse with the schema then."""
        if len(payload) < self.size:
            return None
        r = self.struct_.unpack_from(payload)
        if r[0::2] != self.tags:
            return None
        return r[1::2]


# ----------------------------------------------------------------------------- events
def log_level(kind: str) -> int:
    """foxglove.Log level of an event kind: bus faults are errors, data faults warnings."""
    if kind in ("bus_error", "bus_down", "rx_overflow"):
        return LOG_LEVELS["ERROR"]
    if kind in ("gap", "unknown_id", "bad_length"):
        return LOG_LEVELS["WARNING"]
    return LOG_LEVELS["INFO"]


def _string(field_tag: bytes, text: str) -> bytes:
    raw = text.encode()
    return field_tag + varint(len(raw)) + raw if raw else b""


def event_fields(kind: str, source: str, detail: str,
                 data: Mapping[str, Any]) -> tuple[str, str, str]:
    """``(message, name, file)`` of a foxglove.Log for an event: the message is
    ``[kind] detail`` (readable in Foxglove's log panel), the name the source, and ``file`` the
    kind and the structured data as compact JSON: everything a reader needs, losslessly."""
    return (f"[{kind}] {detail}", source,
            json.dumps({"kind": kind, "data": dict(data)}, separators=(",", ":")))


def event_from_fields(message: str, name: str, file: str) -> tuple[str, str, str, dict[str, Any]]:
    """``(kind, source, detail, data)`` back from :func:`event_fields`' output."""
    d = json.loads(file)
    kind = str(d["kind"])
    return kind, name, message.removeprefix(f"[{kind}] "), dict(d.get("data") or {})


def encode_event(t_ns: int, kind: str, source: str, detail: str,
                 data: Mapping[str, Any]) -> bytes:
    """A ``foxglove.Log`` message of one event (see :func:`event_fields`)."""
    message, name, file = event_fields(kind, source, detail, data)
    level = log_level(kind)
    return (TimestampEncoder().field(t_ns) + (b"\x10" + varint(level) if level else b"")
            + _string(b"\x1a", message) + _string(b"\x22", name) + _string(b"\x2a", file))
