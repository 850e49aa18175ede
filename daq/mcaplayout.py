"""Convert a format 2 recording between its layouts, ``per-sample`` and ``batched``:
:func:`relayout` (``rigtwin upgrade --layout``).

Streams: one chunk of the source at a time, each becoming one chunk of the copy (the same
time spans). Frames and samples are re-encoded with their exact times, values and receive
times; events, other channels (``/twin/*``), attachments and metadata are copied;
``rigtwin.test`` gets the new ``layout``. Expanding batches into per-sample messages sorts
each chunk by receive time, which restores the order the frames arrived in.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from daq import mcapv2
from daq.errors import ConfigError, RecordingError
from daq.mcapbatch import Batcher
from daq.mcapio import McapSource
from daq.mcapupgrade import frame_message, rewrite_output
from daq.mcapwrite import PROFILE, software_version
from daq.outputs import check_output
from daq.proto.batch import raw_batch_file, sample_batch_file
from daq.proto.schemas import SignalSpec, descriptor_set
from daq.schema import (
    LAYOUT_KEY,
    LAYOUTS,
    RAW_BATCH_SCHEMA_NAME,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    SIGNAL_BATCH_SCHEMA_PREFIX,
    SIGNALS_PREFIX,
    TEST_METADATA,
)

__all__ = ["RelayoutResult", "relayout"]


@dataclass(frozen=True)
class RelayoutResult:
    path: Path
    layout: str
    frames: int
    samples: int
    copied: int  # events and other channels' messages, copied unchanged
    bytes_in: int
    bytes_out: int

    def format(self) -> str:
        return (f"wrote {self.frames} frames, {self.samples} samples (+{self.copied} other "
                f"messages copied) in the {self.layout} layout: {self.path} "
                f"({self.bytes_in / 1e6:.2f} MB -> {self.bytes_out / 1e6:.2f} MB)")


def relayout(src: str | Path, dst: str | Path, layout: str, *, force: bool = False,
             progress: Callable[[int], None] | None = None) -> RelayoutResult:
    """Write ``dst``, the ``layout`` copy of the format 2 recording ``src``.

    ``progress`` is called with the number of source messages done since its last call.
    """
    if layout not in LAYOUTS:
        raise ConfigError(f"layout {layout!r}: expected {' or '.join(LAYOUTS)}")
    src_p, dst_p = Path(src), Path(dst)
    check_output(dst_p, force=force, inputs=(src_p,), what="converted recording")
    with McapSource(src_p) as rec:
        if rec.format_version != 2:
            raise RecordingError(f"{src_p}: format {rec.format_version}; the layouts are "
                                 "format 2's (upgrade it first)")
        if rec.layout == layout:
            raise RecordingError(f"{src_p}: already in the {layout} layout, nothing to do")
        with rewrite_output(dst_p, force=force, what="converted recording") as w:
            counts = _convert(rec, w, layout, progress)
    return RelayoutResult(dst_p, layout, *counts, src_p.stat().st_size, dst_p.stat().st_size)


def _convert(rec: McapSource, w: Writer, layout: str,
             progress: Callable[[int], None] | None) -> tuple[int, int, int]:
    header = rec._reader.get_header()
    w.start(profile=header.profile or PROFILE, library=f"rigtwin {software_version()} relayout")
    batched = layout == "batched"
    summary = rec.summary
    out_ids: dict[int, int] = {}
    kind: dict[int, int] = {}  # source channel -> 0 raw, 2 signals, 3 copied
    specs: dict[int, SignalSpec] = {}
    for cid, c in sorted(summary.channels.items()):
        meta = dict(c.metadata)
        dec = rec._decoder(cid) if c.topic == RAW_TOPIC or \
            c.topic.startswith(SIGNALS_PREFIX) else None
        if c.topic == RAW_TOPIC:
            sid = w.register_schema(RAW_BATCH_SCHEMA_NAME, "protobuf",
                                    descriptor_set(raw_batch_file())) if batched else \
                w.register_schema(RAW_SCHEMA_NAME, "protobuf", mcapv2.raw_schema())
            out_ids[cid], kind[cid] = w.register_channel(c.topic, "protobuf", sid, meta), 0
        elif isinstance(dec, mcapv2.SampleDecoder | mcapv2.SampleBatchDecoder):
            units = json.loads(meta.get("units", "{}"))
            spec = SignalSpec(dec.message, dec.spec.signals,
                              tuple(str(units.get(s, "")) for s in dec.spec.signals))
            specs[cid] = spec
            sid = w.register_schema(SIGNAL_BATCH_SCHEMA_PREFIX + spec.message, "protobuf",
                                    descriptor_set(sample_batch_file(spec))) if batched else \
                w.register_schema(spec.full_name, "protobuf", mcapv2.signal_schema(spec))
            out_ids[cid], kind[cid] = w.register_channel(c.topic, "protobuf", sid, meta), 2
        else:  # events (the same in both layouts) and any other channel
            s = summary.schemas.get(c.schema_id)
            sid = w.register_schema(s.name, s.encoding, s.data) if s is not None else 0
            out_ids[cid], kind[cid] = \
                w.register_channel(c.topic, c.message_encoding, sid, meta), 3
    for a in rec._reader.iter_attachments():
        w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
    raw_out = next((out_ids[c] for c, k in kind.items() if k == 0), None)
    sig_cids = sorted(specs)
    topic_of = {cid: 2 + i for i, cid in enumerate(sig_cids)}  # Batcher topic numbers
    batch_ids = {0: raw_out, **{2 + i: out_ids[c] for i, c in enumerate(sig_cids)}}

    def add(topic: int, log_ns: int, data: bytes, pub_ns: int) -> None:
        out = batch_ids[topic]
        assert out is not None
        w.add_message(out, log_ns, data, pub_ns, 0)

    batcher = Batcher([specs[c] for c in sig_cids], 0, 2, add) if batched else None
    raw_enc = mcapv2.RawEncoder()
    sample_enc = {cid: mcapv2.SampleEncoder([specs[cid]], 0) for cid in sig_cids}
    n = [0, 0, 0]
    done = 0
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        try:
            records = list(rec._read_chunk(ci))
        except RecordingError as exc:
            raise RecordingError(f"{rec.path}: corrupt chunk at byte {ci.chunk_start_offset}"
                                 f": {exc}; 'rigtwin recover' it first") from exc
        # per-sample output: (publish time, order, channel, log time, payload), sorted
        rows: list[tuple[int, int, int, int, bytes]] = []
        for cid, log_ns, pub_ns, payload in records:
            k = kind.get(cid)
            if k is None:
                continue
            try:
                if k == 3:
                    if batcher is not None:
                        w.add_message(out_ids[cid], log_ns, payload, pub_ns, 0)
                    else:
                        rows.append((pub_ns, len(rows), out_ids[cid], log_ns, payload))
                    n[2] += 1
                elif k == 0:
                    n[0] += _frames(rec._decoder(cid), log_ns, payload, batcher, raw_enc, rows,
                                    out_ids[cid])
                else:
                    n[1] += _samples(rec._decoder(cid), log_ns, pub_ns, payload, batcher,
                                     topic_of[cid], sample_enc[cid], rows, out_ids[cid])
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                raise RecordingError(f"{rec.path}: cannot convert the message on "
                                     f"{rec._topics[cid]} at {log_ns} ns: {exc!r}") from exc
            done += 1
            if progress is not None and done % 4096 == 0:
                progress(4096)
        if batcher is not None:
            batcher.flush()
        rows.sort()
        for pub_ns, _o, out, log_ns, payload in rows:
            w.add_message(out, log_ns, payload, pub_ns, 0)
        w.flush()
    for m in rec._reader.iter_metadata():
        meta = dict(m.metadata)
        if m.name == TEST_METADATA:
            meta = {**meta, LAYOUT_KEY: layout, "relayout_from": str(rec.path)}
        w.add_metadata(m.name, meta)
    w.finish()
    if progress is not None and done % 4096:
        progress(done % 4096)
    return n[0], n[1], n[2]


def _frames(dec: Any, log_ns: int, payload: bytes, batcher: Batcher | None,
            enc: mcapv2.RawEncoder, rows: list[tuple[int, int, int, int, bytes]],
            out: int) -> int:
    frames = dec.frames(payload) if isinstance(dec, mcapv2.RawBatchDecoder) \
        else [dec.frame(payload)]
    for f in frames:
        if batcher is not None:
            batcher.add_frame(frame_message(f), f.t_ns, f.channel)
        else:
            rows.append((f.t_ns, len(rows), out, f.t_ns, enc.encode(frame_message(f), f.t_ns,
                                                                     f.channel)))
    return len(frames)


def _samples(dec: Any, log_ns: int, pub_ns: int, payload: bytes, batcher: Batcher | None,
             topic: int, enc: mcapv2.SampleEncoder,
             rows: list[tuple[int, int, int, int, bytes]], out: int) -> int:
    samples = dec.samples(payload) if isinstance(dec, mcapv2.SampleBatchDecoder) \
        else [dec.sample(log_ns, pub_ns, payload)]
    for s in samples:
        if batcher is not None:
            batcher.add_sample(topic, s)
        else:
            _t, log, pub, data = enc.encode(s)
            rows.append((pub, len(rows), out, log, data))
    return len(samples)

