"""Vectorised decoding of many frames of one DBC message with numpy, equal to cantools'.

The bit fields are taken once from cantools' signal definitions (start bit, length, byte
order, sign, scale, offset); a batch of payloads, shape (n, length), is read as one unsigned
integer per frame and every signal is a shift and a mask of it, then ``raw * scale + offset``
in float64: the same operations as cantools' ``decode(..., decode_choices=False)``, so the
values are bit-identical (tests/daq/test_batchcodec.py, hypothesis over random payloads).

:func:`message_decoder` returns None for what this does not cover (multiplexed messages,
float signals, payloads over 8 bytes): the caller decodes those with cantools per frame.
:meth:`MessageDecoder.counter` reads one signal of one frame in Python (the recorder's
counter when it does not need the other values at receive time).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

__all__ = ["BitField", "MessageDecoder", "bit_field", "counter_reader", "message_decoder"]


@dataclass(frozen=True)
class BitField:
    """One signal: bits ``shift .. shift + length - 1`` of the frame read as an integer
    (little-endian frames: byte 0 lowest; big-endian signals: the frame read big-endian)."""

    name: str
    shift: int
    length: int
    big_endian: bool
    signed: bool
    scale: float
    offset: float

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def scalar(self, frame_le: int, frame_be: int) -> int:
        """The raw value from the frame as little- and big-endian integers."""
        raw = ((frame_be if self.big_endian else frame_le) >> self.shift) & self.mask
        if self.signed and raw >> (self.length - 1):
            raw -= 1 << self.length
        return raw


def bit_field(sig: Any, length_bytes: int) -> BitField | None:
    """The :class:`BitField` of a cantools signal in a message of ``length_bytes``, or None
    for a float signal."""
    if sig.is_float:
        return None
    if sig.byte_order == "little_endian":
        shift = sig.start
    else:
        # cantools keeps the DBC start bit of a Motorola signal: its most significant bit,
        # numbered byte * 8 + bit-in-byte (0 = lsb). In the frame read as one big-endian
        # integer, bit i of byte b is bit (L - 1 - b) * 8 + i; the lsb is length - 1 below.
        msb = (length_bytes - 1 - sig.start // 8) * 8 + sig.start % 8
        shift = msb - sig.length + 1
    if shift < 0 or shift + sig.length > 8 * length_bytes:
        return None
    return BitField(sig.name, shift, sig.length, sig.byte_order != "little_endian",
                    bool(sig.is_signed), sig.scale, sig.offset)


class MessageDecoder:
    """Decode frames of one message: :meth:`decode` many at once."""

    def __init__(self, name: str, length: int, fields: Sequence[BitField]) -> None:
        self.name = name
        self.length = length
        self.fields = tuple(fields)
        self.signals = tuple(f.name for f in fields)
        self._big = any(f.big_endian for f in fields)
        self._little = any(not f.big_endian for f in fields)
        # an integer scale (cantools keeps DBC integers as int) makes cantools compute in
        # exact Python ints and round once; float64 gives the same only below 2**53
        self._integer = tuple(_integer(f) and (1 << f.length) * abs(int(f.scale))
                              + abs(f.offset) >= 1 << 53 for f in fields)
        # the common case in one pass over all signals: (n_signals, 1) columns
        self._all_float = not any(self._integer) and not self._big
        col = np.array
        self._shift = col([[f.shift] for f in fields], dtype=np.uint64)
        self._mask = col([[f.mask] for f in fields], dtype=np.uint64)
        self._sign = col([[1 << (f.length - 1) if f.signed and f.length < 64 else 0]
                          for f in fields], dtype=np.uint64)
        self._wrap = col([[float(1 << f.length)] for f in fields])
        self._scale = col([[float(f.scale)] for f in fields])
        self._offset = col([[float(f.offset)] for f in fields])
        self._wide_signed = any(f.signed and f.length > 53 for f in fields)

    def _words(self, data: np.ndarray, big: bool) -> np.ndarray:
        """Each frame (rows of ``data``, uint8) as one uint64."""
        n = data.shape[0]
        padded = np.zeros((n, 8), dtype=np.uint8)
        if big:
            padded[:, 8 - self.length:] = data
            return padded.view(">u8").reshape(n).astype(np.uint64)
        padded[:, :self.length] = data
        return padded.view("<u8").reshape(n)

    def decode(self, data: np.ndarray) -> np.ndarray:
        """Physical values of frames ``data`` (uint8, shape (n, length)): float64 of shape
        (n_signals, n), in the DBC's signal order."""
        data = np.ascontiguousarray(data, dtype=np.uint8)
        if data.ndim != 2 or data.shape[1] != self.length:
            raise ValueError(f"{self.name}: frames of shape {data.shape}, expected "
                             f"(n, {self.length})")
        if self._all_float and not self._wide_signed:
            return self._decode_words(self._words(data, False))
        le = self._words(data, False) if self._little else None

        be = self._words(data, True) if self._big else None
        out = np.empty((len(self.fields), data.shape[0]))
        for i, f in enumerate(self.fields):
            word = be if f.big_endian else le
            assert word is not None
            raw = (word >> np.uint64(f.shift)) & np.uint64(f.mask)
            val: np.ndarray
            if f.signed:
                val = raw.astype(np.int64)
                if f.length < 64:
                    val = np.where(raw >> np.uint64(f.length - 1), val - (1 << f.length), val)
            else:
                val = raw
            if f.scale == 1 and f.offset == 0:
                out[i] = val  # one rounding (uint64/int64 -> float64), as float(int)
            elif self._integer[i]:  # int scale: an exact int product, as Python's
                prod = val.astype(np.int64) * int(f.scale)
                out[i] = (prod + f.offset).astype(np.float64) if isinstance(f.offset, int) \
                    else prod.astype(np.float64) + f.offset
            else:
                out[i] = val.astype(np.float64) * f.scale + f.offset
        return out

    def _decode_words(self, words: np.ndarray) -> np.ndarray:
        """The common case (little-endian fields, float64-exact) on frames as uint64."""
        raw = (words[None, :] >> self._shift) & self._mask
        val: np.ndarray = raw.astype(np.float64)
        neg = (raw & self._sign) != 0
        if neg.any():  # two's complement: exact in float64 (both below 2**53 here)
            val = np.where(neg, val - self._wrap, val)
        return val * self._scale + self._offset

    def decode_bytes(self, payloads: Sequence[bytes]) -> np.ndarray:
        """:meth:`decode` of a list of payloads (each ``length`` bytes)."""
        flat = b"".join(payloads)
        if self.length == 8 and self._all_float and not self._wide_signed and \
                len(flat) == 8 * len(payloads):  # the rig's frames: no copy, no padding
            return self._decode_words(np.frombuffer(flat, dtype="<u8"))
        arr = np.frombuffer(flat, dtype=np.uint8)
        return self.decode(arr.reshape(len(payloads), self.length))

    def field(self, name: str) -> BitField:
        return self.fields[self.signals.index(name)]


def _integer(f: BitField) -> bool:
    return isinstance(f.scale, int)


def message_decoder(msg: Any) -> MessageDecoder | None:
    """A :class:`MessageDecoder` of a cantools message, or None when it needs cantools
    (multiplexed, a float signal, longer than 8 bytes, no signals)."""
    if msg.is_multiplexed() or not 0 < msg.length <= 8 or not msg.signals:
        return None
    fields = []
    for sig in msg.signals:
        f = bit_field(sig, msg.length)
        if f is None or (_integer(f) and not (f.scale == 1 and f.offset == 0) and
                         (1 << f.length) * abs(int(f.scale)) + abs(f.offset) >= 1 << 62):
            return None  # int64 would overflow where cantools' Python ints do not
        fields.append(f)
    return MessageDecoder(msg.name, msg.length, fields)


def counter_reader(msg: Any, counter: str | None) -> Callable[[bytes], dict[str, Any]] | None:
    """``data -> {counter: value}`` for one frame of a cantools message, as cantools would
    decode that signal (no counter: ``{}``); None when :func:`message_decoder` cannot read the
    message (the values then need cantools per frame anyway)."""
    dec = message_decoder(msg)
    if dec is None:
        return None
    if counter is None:
        return lambda data: {}
    f = dec.field(counter)
    order: Literal["big", "little"] = "big" if f.big_endian else "little"
    shift, mask, from_bytes = f.shift, f.mask, int.from_bytes
    if f.scale == 1 and f.offset == 0 and not f.signed:  # the usual rolling counter
        return lambda data: {counter: (from_bytes(data, order) >> shift) & mask}

    def read(data: bytes) -> dict[str, Any]:
        word = from_bytes(data, order)
        return {counter: f.scalar(word, word) * f.scale + f.offset}

    return read
