"""Decoded signals of one message as numpy columns, straight from the chunks (format 2).

The per-message path (:meth:`daq.mcapio.McapSource.samples`) builds a Python object per
sample. Here each chunk is decompressed once and the MCAP message index of the channel (log
time and offset of every message, 16 bytes each) is read with ``np.frombuffer`` (files
written since the recorder stopped writing message indexes: the record headers of the chunk
are walked once, ~0.4 µs a record, for all the channels asked for); the doubles
sit at a fixed offset in every payload the recorder wrote (:class:`daq.proto.wire.
SignalLayout`), so one fancy-indexing gather per chunk reads all samples, and the tag bytes
are checked in the same pass. A chunk without a message index, or with a payload of another
layout, takes the per-message path for that chunk.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.records import ChunkIndex

from daq.errors import RecordingError
from daq.mcapchunks import ChunkError
from daq.mcapv2 import SampleBatchDecoder, SampleDecoder, layout_dtype
from daq.proto.batch import span_ts_ns, spans

if TYPE_CHECKING:
    from daq.mcapio import McapSource

_MSG_PREFIX = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel id, sequence, log and publish
_INDEX_ENTRY = np.dtype([("t", "<u8"), ("o", "<u8")])
_HEAD = struct.Struct("<BQHIQ")  # opcode, record length, channel id, sequence, log time
_OP_MESSAGE = 0x05


Columns = tuple[np.ndarray, np.ndarray]  # t_ns int64 (n,), values float64 (n_signals, n)


def signal_columns(src: McapSource, channels: dict[int, SampleDecoder],
                   start_ns: int | None, end_ns: int | None) -> dict[int, Columns]:
    """``{channel id: (t_ns, values)}`` of the given channels, by time; every chunk is
    decompressed once for all of them."""
    times: dict[int, list[np.ndarray]] = {c: [] for c in channels}
    cols: dict[int, list[np.ndarray]] = {c: [] for c in channels}
    layouts = {c: (layout_dtype(d.layout), np.array(d.layout.tags)) for c, d in channels.items()}
    for ci in src._chunks(set(channels), start_ns, end_ns):
        try:
            data = np.frombuffer(src.chunk_bytes(ci), dtype=np.uint8)
        except ChunkError as exc:
            raise src._damaged(exc.damage) from exc
        scanned = None if ci.message_index_offsets else _scan(data, set(channels))
        for cid, dec in channels.items():
            dtype, tags = layouts[cid]
            idx = _index(src, ci, cid) if scanned is None else scanned.get(cid)
            got = None if idx is None else _gather(idx, data, cid, dtype, tags, start_ns,
                                                   end_ns)
            if got is None:  # no index or another layout: one message at a time
                got = _one_by_one(src, ci, cid, dec, start_ns, end_ns)
            times[cid].append(got[0])
            cols[cid].append(got[1])
    out: dict[int, Columns] = {}
    for cid, dec in channels.items():
        n_sig = len(dec.layout.tags)
        if not times[cid]:
            out[cid] = (np.zeros(0, dtype=np.int64), np.zeros((n_sig, 0)))
            continue
        t = np.concatenate(times[cid])
        v = np.concatenate(cols[cid], axis=1)
        if t.size > 1 and bool((np.diff(t) < 0).any()):  # chunks or messages out of order
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[:, order]
        out[cid] = (t, v)
    return out


def batch_columns(src: McapSource, channels: dict[int, SampleBatchDecoder],
                  start_ns: int | None, end_ns: int | None) -> dict[int, Columns]:
    """:func:`signal_columns` of batched channels. Each batch already holds a time array and
    one packed array per signal: their byte ranges are found with one tight loop per message
    (:func:`daq.proto.batch.spans`), joined per field and read with one ``np.frombuffer``
    each at the end. A batch of another shape is decoded on its own."""
    topics = [src._topics[c] for c in channels]
    t_parts: dict[int, list[bytes]] = {c: [] for c in channels}
    v_parts: dict[int, list[list[bytes]]] = {c: [[] for _ in d.numbers]
                                             for c, d in channels.items()}
    origins: dict[int, list[tuple[int, int]]] = {c: [] for c in channels}  # (origin, n)
    other: dict[int, list[Columns]] = {c: [] for c in channels}
    origin_of: dict[bytes, int] = {}
    if channels:
        for _topic, m in src.messages(topics, src._widen(topics, start_ns), end_ns,
                                      file_order=True):
            cid, payload = m[0], m[3]
            dec = channels[cid]
            sp = spans(payload)
            ts = sp.get(2) if sp is not None else None
            if sp is None or ts is None or ts[1] % 8 or 4 not in sp or \
                    sp[4][1] != ts[1] or any(sp.get(k, (0, -1))[1] != ts[1] for k in dec.numbers):
                try:
                    b = dec.batch(payload)
                except (ValueError, IndexError, KeyError) as exc:
                    raise RecordingError(f"{src.path}: bad signal batch on {src._topics[cid]} "
                                         f"at {m[1]} ns: {exc}") from exc
                other[cid].append((b.t_ns, b.values))
                continue
            o = sp.get(3)
            key = payload[o[0]:o[0] + o[1]] if o is not None else b""
            origin = origin_of.get(key)
            if origin is None:
                origin = origin_of[key] = span_ts_ns(payload, o)
            origins[cid].append((origin, ts[1] // 8))
            t_parts[cid].append(payload[ts[0]:ts[0] + ts[1]])
            for parts, k in zip(v_parts[cid], dec.numbers, strict=True):
                at, n = sp[k]
                parts.append(payload[at:at + n])
    out: dict[int, Columns] = {}
    for cid, dec in channels.items():
        n_sig = len(dec.numbers)
        ts_list = [np.zeros(0, dtype=np.int64)]
        vs_list = [np.zeros((n_sig, 0))]
        if origins[cid]:
            o_arr = np.array(origins[cid], dtype=np.int64)
            t_s = np.frombuffer(b"".join(t_parts[cid]), dtype="<f8")
            ts_list.append(np.repeat(o_arr[:, 0], o_arr[:, 1]) +
                           np.rint(t_s * 1e9).astype(np.int64))
            vs_list.append(np.stack([np.frombuffer(b"".join(p), dtype="<f8")
                                     for p in v_parts[cid]]) if n_sig else
                           np.zeros((0, t_s.size)))
        for t_o, v_o in other[cid]:
            ts_list.append(t_o)
            vs_list.append(v_o)
        t = np.concatenate(ts_list)
        v = np.concatenate(vs_list, axis=1).astype(float, copy=False)
        keep = np.ones(t.size, dtype=bool)
        if start_ns is not None:
            keep &= t >= start_ns
        if end_ns is not None:
            keep &= t < end_ns
        if not bool(keep.all()):
            t, v = t[keep], v[:, keep]
        if t.size > 1 and bool((np.diff(t) < 0).any()):
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[:, order]
        out[cid] = (t, v)
    return out


def _one_by_one(src: McapSource, ci: ChunkIndex, cid: int, dec: SampleDecoder,
                start_ns: int | None, end_ns: int | None) -> Columns:
    t_list: list[int] = []
    v_list: list[tuple[float, ...]] = []
    for m in src._read_chunk(ci, {cid}):
        if (start_ns is None or m[1] >= start_ns) and (end_ns is None or m[1] < end_ns):
            t_list.append(m[1])
            v_list.append(dec.values(m[3]))
    n_sig = len(dec.layout.tags)
    return (np.array(t_list, dtype=np.int64),
            np.array(v_list, dtype=float).reshape(len(v_list), n_sig).T)


def _scan(data: np.ndarray, cids: set[int]) -> dict[int, np.ndarray] | None:
    """``{channel: (log time, record offset) entries}`` of a chunk without message indexes,
    from its record headers; None when a record runs past the end (the per-message path then
    reports the damage)."""
    buf = data.data
    head = _HEAD.unpack_from
    found: dict[int, list[int]] = {c: [] for c in cids}
    get = found.get
    pos, end = 0, len(buf)
    try:
        while pos < end:
            op, length, cid, _seq, log_t = head(buf, pos)
            if op == _OP_MESSAGE:
                rows = get(cid)
                if rows is not None:
                    rows += (log_t, pos)
            pos += 9 + length
    except struct.error:  # a record header cut short
        return None
    if pos != end:
        return None
    return {c: np.array(rows, dtype=np.uint64).view(_INDEX_ENTRY) for c, rows in found.items()}


def _index(src: McapSource, ci: ChunkIndex, cid: int) -> np.ndarray | None:
    """The message index of ``cid`` in chunk ``ci`` as (log time, offset) entries (empty when
    the chunk has none of the channel); None when it cannot be read."""
    off = ci.message_index_offsets.get(cid)
    if off is None:
        return np.zeros(0, dtype=_INDEX_ENTRY)
    head = src.read_at(off, 1 + 8 + 2 + 4)
    if len(head) < 15 or head[0] != 0x07 or int.from_bytes(head[9:11], "little") != cid:
        return None
    n_bytes = int.from_bytes(head[11:15], "little")
    raw = src.read_at(off + 15, n_bytes)
    if len(raw) != n_bytes or n_bytes % 16:
        return None
    return np.frombuffer(raw, dtype=_INDEX_ENTRY)


def _gather(idx: np.ndarray, data: np.ndarray, cid: int, dtype: np.dtype[Any],
            tags: np.ndarray, start_ns: int | None, end_ns: int | None) -> Columns | None:
    """The samples at the (log time, offset) entries ``idx`` of one channel, in the time
    window; None when a record there is not a message of the layout."""
    keep = np.ones(len(idx), dtype=bool)
    if start_ns is not None:
        keep &= idx["t"] >= np.uint64(max(start_ns, 0))
    if end_ns is not None:
        keep &= idx["t"] < np.uint64(max(end_ns, 0))
    idx = idx[keep]
    size = dtype.itemsize
    rec_at = idx["o"].astype(np.int64)
    if rec_at.size and int(rec_at.max()) + _MSG_PREFIX + size > data.size:
        return None
    # every indexed record is a message of this channel long enough for the layout
    if rec_at.size:
        if not bool((data[rec_at] == 0x05).all()):
            return None
        lengths = _u64(data, rec_at + 1)
        chans = data[rec_at + 9].astype(np.int64) | (data[rec_at + 10].astype(np.int64) << 8)
        if not bool((chans == cid).all()) or bool((lengths < 22 + size).any()):
            return None
    gathered = data[(rec_at + _MSG_PREFIX)[:, None] + np.arange(size)]
    rows = np.ascontiguousarray(gathered).view(dtype).reshape(len(rec_at))
    n_sig = len(tags)
    if n_sig and rows.size:
        got = np.stack([rows[f"t{i}"] for i in range(n_sig)])
        if not bool((got == tags[:, None]).all()):
            return None
    vals = np.stack([rows[f"v{i}"] for i in range(n_sig)]) if n_sig else \
        np.zeros((0, rows.size))
    return idx["t"].astype(np.int64), vals.astype(float, copy=False)


def _u64(data: np.ndarray, at: np.ndarray) -> np.ndarray:
    b = data[at[:, None] + np.arange(8)]
    return np.ascontiguousarray(b).view("<u8").reshape(len(at))
