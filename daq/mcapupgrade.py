"""Convert a version 1 (JSON) recording to version 2 (protobuf): :func:`upgrade`.

Streams: one pass over the chunks in file order, one chunk in memory at a time; each chunk
of the source becomes one chunk of the copy (same time spans: what recover and the readers'
windows see does not change). Raw frames,
decoded samples and events are re-encoded (same log and publish times, same sequence
numbers); any other channel (e.g. the twin's ``/twin/*`` JSON added by ``rigtwin replay``),
the attachments and the metadata are copied as they are; ``rigtwin.test`` gains
``format_version = 2`` and ``upgraded_from``.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
from mcap.writer import CompressionType, Writer

from daq import mcapv1, mcapv2
from daq.errors import RecordingError
from daq.mcapio import McapSource
from daq.mcapwrite import PROFILE, software_version
from daq.outputs import check_output, exclusive_output
from daq.proto.schemas import SignalSpec
from daq.schema import (
    DBC_ATTACHMENT,
    EVENTS_TOPIC,
    FORMAT_KEY,
    LOG_SCHEMA_NAME,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    SIGNALS_PREFIX,
    TEST_METADATA,
    RawFrame,
)


@dataclass(frozen=True)
class UpgradeResult:
    path: Path
    messages: int
    frames: int
    samples: int
    events: int
    copied: int  # messages of other channels, copied unchanged
    bytes_in: int
    bytes_out: int

    def format(self) -> str:
        return (f"upgraded {self.frames} frames, {self.samples} samples, {self.events} events"
                + (f" (+{self.copied} other messages copied)" if self.copied else "")
                + f" to format 2: {self.path} ({self.bytes_in / 1e6:.2f} MB -> "
                f"{self.bytes_out / 1e6:.2f} MB)")


def _specs(src: McapSource) -> dict[str, SignalSpec]:
    """Signal message types of the file: DBC order from its ``rig.dbc`` attachment when the
    DBC has the message with the same signals, else the order of the v1 JSON schema."""
    db: Any = None
    with contextlib.suppress(Exception):  # no usable DBC: the schema order it is
        text = src.attachments().get(DBC_ATTACHMENT)
        if text is not None:
            db = cantools.database.load_string(text.decode(), database_format="dbc",
                                               strict=False)
    out: dict[str, SignalSpec] = {}
    for c in src.summary.channels.values():
        if not c.topic.startswith(SIGNALS_PREFIX) or c.message_encoding != "json":
            continue
        name = c.topic[len(SIGNALS_PREFIX):]
        schema = src.summary.schemas.get(c.schema_id)
        try:
            names = mcapv1.signal_names(json.loads(schema.data)) if schema else ()
        except ValueError as exc:
            raise RecordingError(f"{src.path}: channel {c.topic}: unreadable JSON schema: "
                                 f"{exc}") from exc
        units: dict[str, str] = {}
        if db is not None:
            with contextlib.suppress(KeyError):
                msg = db.get_message_by_name(name)
                if {s.name for s in msg.signals} == set(names):
                    units = {s.name: s.unit or "" for s in msg.signals}
        if not units:
            units = dict.fromkeys(names, "")
        out[name] = SignalSpec(name, tuple(units), tuple(units.values()))
    return out


def upgrade(src: str | Path, dst: str | Path, *, force: bool = False,
            progress: Callable[[int], None] | None = None) -> UpgradeResult:
    """Write ``dst``, the version 2 copy of the version 1 recording ``src``.

    ``dst`` must not exist (unless ``force``) and is never ``src``; ``progress`` is called with
    the number of messages done since its last call. A file already in version 2 is refused.
    """
    src_p, dst_p = Path(src), Path(dst)
    check_output(dst_p, force=force, inputs=(src_p,), what="upgraded recording")
    with McapSource(src_p) as rec:
        if rec.format_version != 1:
            raise RecordingError(f"{src_p}: already format version {rec.format_version}, "
                                 "nothing to upgrade")
        with rewrite_output(dst_p, force=force, what="upgraded recording") as w:
            counts = _convert(rec, w, progress)
    return UpgradeResult(dst_p, sum(counts), *counts, src_p.stat().st_size,
                         dst_p.stat().st_size)


@contextlib.contextmanager
def rewrite_output(dst: Path, *, force: bool, what: str) -> Iterator[Writer]:
    """The MCAP writer of a rewritten recording on ``dst`` (:func:`daq.outputs.exclusive_output`:
    locked, removed on failure): its chunks are the source's, flushed per source chunk by the
    converter and never split by size."""
    with exclusive_output(dst, force=force, what=what) as fh:
        yield Writer(fh, chunk_size=1 << 62, compression=CompressionType.ZSTD)


def _convert(rec: McapSource, w: Writer,
             progress: Callable[[int], None] | None) -> tuple[int, int, int, int]:
    header = rec._reader.get_header()
    w.start(profile=header.profile or PROFILE, library=f"rigtwin {software_version()} upgrade")
    specs = _specs(rec)
    summary = rec.summary
    out_ids: dict[int, int] = {}
    kind: dict[int, int] = {}  # source channel -> 0 raw, 1 event, 2 signal, 3 copied
    encoders: dict[int, Any] = {}
    raw_enc = mcapv2.RawEncoder()
    for cid, c in sorted(summary.channels.items()):
        meta = dict(c.metadata)
        if c.message_encoding == "json" and c.topic == RAW_TOPIC:
            rec._decoder(cid)  # our v1 raw schema, else RecordingError
            sid = w.register_schema(RAW_SCHEMA_NAME, "protobuf", mcapv2.raw_schema())
            out_ids[cid], kind[cid] = w.register_channel(c.topic, "protobuf", sid, meta), 0
        elif c.message_encoding == "json" and c.topic == EVENTS_TOPIC:
            sid = w.register_schema(LOG_SCHEMA_NAME, "protobuf", mcapv2.log_schema())
            out_ids[cid], kind[cid] = w.register_channel(c.topic, "protobuf", sid, meta), 1
        elif c.message_encoding == "json" and c.topic[len(SIGNALS_PREFIX):] in specs:
            spec = specs[c.topic[len(SIGNALS_PREFIX):]]
            sid = w.register_schema(spec.full_name, "protobuf", mcapv2.signal_schema(spec))
            meta = {**meta, **mcapv2.units_metadata(spec)}
            out_ids[cid], kind[cid] = w.register_channel(c.topic, "protobuf", sid, meta), 2
            encoders[cid] = mcapv2.SampleEncoder([spec], 0)
        else:
            s = summary.schemas.get(c.schema_id)
            sid = w.register_schema(s.name, s.encoding, s.data) if s is not None else 0
            out_ids[cid], kind[cid] = \
                w.register_channel(c.topic, c.message_encoding, sid, meta), 3
    for a in rec._reader.iter_attachments():
        w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
    n = [0, 0, 0, 0]
    seqs: dict[int, int] = {}
    done = 0
    topics = {cid: c.topic for cid, c in summary.channels.items()}
    # chunk for chunk in file order: the copy keeps the recorder's time-bounded chunks
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        try:
            records = rec._read_chunk(ci)
        except RecordingError as exc:
            raise RecordingError(f"{rec.path}: corrupt chunk at byte {ci.chunk_start_offset}"
                                 f": {exc}; 'rigtwin recover' it first") from exc
        for cid, log_ns, pub_ns, payload in records:
            k = kind.get(cid)
            if k is None:
                continue
            topic = topics[cid]
            try:
                if k == 0:
                    f = mcapv1.frame(payload)
                    data = raw_enc.encode(frame_message(f), f.t_ns, f.channel)
                elif k == 1:
                    data = mcapv2.event_bytes(mcapv1.event(payload))
                elif k == 2:
                    sample = mcapv1.sample(topic[len(SIGNALS_PREFIX):], payload)
                    data = encoders[cid].encode(sample)[3]
                else:
                    data = payload
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                raise RecordingError(f"{rec.path}: cannot convert the message on {topic} at "
                                     f"{log_ns} ns: {exc!r}") from exc
            seq = seqs[cid] = seqs.get(cid, 0) + 1
            w.add_message(out_ids[cid], log_ns, data, pub_ns, seq & 0xFFFFFFFF)
            n[k] += 1
            done += 1
            if progress is not None and done % 4096 == 0:
                progress(4096)
        w.flush()
    for m in rec._reader.iter_metadata():
        meta = dict(m.metadata)
        if m.name == TEST_METADATA:
            meta = {**meta, FORMAT_KEY: "2", "upgraded_from": str(rec.path)}
        w.add_metadata(m.name, meta)
    w.finish()
    if progress is not None and done % 4096:
        progress(done % 4096)
    return n[0], n[2], n[1], n[3]


def frame_message(f: RawFrame) -> can.Message:
    """The python-can message of a stored frame, its DLC kept (re-encoding keeps its bytes)."""
    return can.Message(arbitration_id=f.arbitration_id, data=f.data,
                       is_extended_id=f.is_extended_id, channel=f.channel or None,
                       dlc=len(f.data) if f.dlc is None else f.dlc, is_rx=f.is_rx,
                       is_fd=f.is_fd, bitrate_switch=f.bitrate_switch,
                       error_state_indicator=f.error_state_indicator,
                       is_remote_frame=f.is_remote_frame, is_error_frame=f.is_error_frame,
                       check=False)
