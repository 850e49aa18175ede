"""The records inside an MCAP chunk, walked with ``struct`` (for the readers in this package).

mcap's own ``breakup_chunk`` builds an object per record and costs ~12 µs each: too slow to
stream 4 kHz of frames. A damaged chunk is reported as a :class:`ChunkDamage`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass

import zstandard
from mcap.records import Chunk

from daq.errors import RecordingError

# a message as read: (channel id, log_time, publish_time, payload)
Msg = tuple[int, int, int, bytes]


def why(exc: BaseException) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc) or \
        type(exc).__name__


@dataclass(frozen=True)
class ChunkDamage:
    """A chunk whose CRC or decompression failed: its messages are unreadable."""

    offset: int
    start_ns: int
    end_ns: int
    reason: str


_REC_HEAD = struct.Struct("<BQ")  # opcode, record length
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_OP_MESSAGE = 0x05


def decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        return bytes(zstandard.decompress(chunk.data, chunk.uncompressed_size))
    if chunk.compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped, unused-ignore]

        return bytes(lz4.frame.decompress(chunk.data))
    if chunk.compression == "":
        return bytes(chunk.data)
    raise RecordingError(f"unsupported chunk compression {chunk.compression!r}")


def walk(data: bytes, ids: set[int] | None) -> list[Msg]:
    """Every message of an uncompressed chunk at once; a record running past the end is
    corruption (RecordingError or struct.error, mapped to the chunk by the caller)."""
    return list(_records(data, ids))


def iwalk(data: bytes, ids: set[int] | None) -> Iterator[Msg]:
    """:func:`walk` one message at a time, so a reader never stalls for a whole chunk."""
    try:
        yield from _records(data, ids)
    except (struct.error, RecordingError) as exc:
        raise ChunkError(ChunkDamage(-1, 0, 0, why(exc))) from exc


def _records(data: bytes, ids: set[int] | None) -> Iterator[Msg]:
    rec, head = _REC_HEAD.unpack_from, _MSG_HEAD.unpack_from
    pos, end = 0, len(data)
    while pos < end:
        op, length = rec(data, pos)
        body = pos + 9
        nxt = body + length
        if nxt > end or (op == _OP_MESSAGE and length < 22):
            raise RecordingError(f"record at chunk byte {pos} is cut short")
        if op == _OP_MESSAGE:
            cid, _seq, log_t, pub_t = head(data, body)
            if ids is None or cid in ids:
                yield cid, log_t, pub_t, data[body + 22:nxt]
        pos = nxt


class ChunkError(RecordingError):
    """A damaged chunk, caught by the readers and reported as a RecordingError naming it."""

    def __init__(self, damage: ChunkDamage) -> None:
        super().__init__(damage.reason)
        self.damage = damage


