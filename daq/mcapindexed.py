"""A few channels' messages of one chunk found through its message indexes, instead of walking
every record of the chunk.

``rigtwin info`` reads the events of a long recording: one ``/events`` message among ~40,000
frame and sample records in each chunk holding one. Walking the records costs two ``struct``
unpacks per record (about 1.5 s for the 120 chunks of a 60-minute, 120-test file); the chunk's
MessageIndex record of the channel lists the offsets directly.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

import numpy as np
from mcap.records import ChunkIndex

from daq.mcapchunks import Msg

_REC_HEAD = struct.Struct("<BQ")  # opcode, record length
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_ENTRY = np.dtype([("t", "<u8"), ("o", "<u8")])  # MessageIndex entry: log time, chunk offset


def indexed_records(read_at: Callable[[int, int], bytes], ci: ChunkIndex, data: bytes,
                    ids: set[int]) -> list[Msg] | None:
    """The messages of channels ``ids`` in chunk ``ci`` (``data``: its records, decompressed
    and CRC-checked), in file order, located by the chunk's message indexes (``read_at(offset,
    size)`` reads the file). None when the chunk has no message indexes or one does not match
    the records: the caller then walks the chunk."""
    if not ci.message_index_offsets:
        return None
    at: list[int] = []
    for cid in ids:
        off = ci.message_index_offsets.get(cid)
        if off is None:  # indexed chunk without this channel
            continue
        head = read_at(off, 1 + 8 + 2 + 4)
        if len(head) < 15 or head[0] != _OP_MESSAGE_INDEX or \
                int.from_bytes(head[9:11], "little") != cid:
            return None
        n_bytes = int.from_bytes(head[11:15], "little")
        raw = read_at(off + 15, n_bytes)
        if len(raw) != n_bytes or n_bytes % _ENTRY.itemsize:
            return None
        at += np.frombuffer(raw, dtype=_ENTRY)["o"].tolist()
    at.sort()
    out: list[Msg] = []
    end = len(data)
    rec, head_of = _REC_HEAD.unpack_from, _MSG_HEAD.unpack_from
    for pos in at:
        if pos + 9 + 22 > end:
            return None
        op, length = rec(data, pos)
        body = pos + 9
        if op != _OP_MESSAGE or length < 22 or body + length > end:
            return None
        cid, _seq, log_t, pub_t = head_of(data, body)
        if cid not in ids:
            return None
        out.append((cid, log_t, pub_t, data[body + 22:body + length]))
    return out
