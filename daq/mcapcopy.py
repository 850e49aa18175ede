"""Copy an MCAP recording and add channels to the copy (e.g. the twin's simulated signals).

The source is never modified. Everything in it is carried over: schemas, channels, messages
(in log-time order), attachments and metadata records; the added channels' messages are merged
in by log time, so a viewer scrubbing the copy sees measured and simulated data side by side.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from daq.errors import RecordingError
from daq.mcapopen import _READ_ERRORS, open_recording
from daq.mcapwrite import PROFILE
from daq.outputs import same_file

_CHUNK_BYTES = 1 << 20


@dataclass(frozen=True)
class ExtraChannel:
    """A JSON channel to add: ``messages`` yields ``(log_time_ns, payload dict)`` sorted by time."""

    topic: str
    schema_name: str
    schema: dict[str, Any]
    messages: Iterable[tuple[int, dict[str, Any]]]


def _encoded(messages: Iterable[tuple[int, dict[str, Any]]], order: int,
             channel_id: int) -> Iterator[tuple[int, int, int, int, bytes]]:
    # a function, not a generator expression in the loop: that would bind the last channel id
    for t, d in messages:
        yield t, order, channel_id, t, json.dumps(d, allow_nan=False).encode()


def copy_with_channels(
    src: str | Path,
    dst: str | Path,
    extra: Sequence[ExtraChannel],
    *,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
) -> Path:
    """Write ``dst``: all of ``src`` plus the ``extra`` channels and ``metadata`` records.

    Returns the path written. Raises RecordingError naming the file when the source is
    unreadable, a topic already exists in the source, or the destination cannot be written.
    """
    src_p, dst_p = Path(src), Path(dst)
    if src_p.resolve() == dst_p.resolve() or same_file(src_p, dst_p):  # hard links too
        raise RecordingError(f"{dst_p}: refusing to overwrite the source recording")
    tmp = dst_p.with_name(dst_p.name + ".part")
    try:
        # the destination first: open_recording reports any error inside it as a corrupt source
        with open(tmp, "wb") as fh, open_recording(src_p) as reader:
            summary = reader.get_summary()
            assert summary is not None  # open_recording checked
            header = reader.get_header()
            existing = {c.topic for c in summary.channels.values()}
            clash = [e.topic for e in extra if e.topic in existing]
            if clash:
                raise RecordingError(f"{src_p}: already has channel(s) {', '.join(clash)}")
            w = Writer(fh, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
            w.start(profile=header.profile or PROFILE, library=header.library)
            schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data)
                          for sid, s in summary.schemas.items()}
            channel_ids = {
                cid: w.register_channel(c.topic, c.message_encoding,
                                        schema_ids.get(c.schema_id, 0), dict(c.metadata))
                for cid, c in summary.channels.items()
            }
            streams: list[Iterator[tuple[int, int, int, int, bytes]]] = [
                ((m.log_time, 0, channel_ids[c.id], m.publish_time, m.data)
                 for _s, c, m in reader.iter_messages(log_time_order=True))
            ]
            for k, e in enumerate(extra, start=1):
                sid = w.register_schema(e.schema_name, "jsonschema",
                                        json.dumps(e.schema).encode())
                cid = w.register_channel(e.topic, "json", sid)
                streams.append(_encoded(e.messages, k, cid))
            seq: dict[int, int] = {}
            for log_ns, _k, cid, pub_ns, data in heapq.merge(*streams):
                seq[cid] = seq.get(cid, -1) + 1
                w.add_message(cid, log_time=log_ns, data=data, publish_time=pub_ns,
                              sequence=seq[cid] & 0xFFFFFFFF)
            for att in reader.iter_attachments():
                w.add_attachment(att.create_time, att.log_time, att.name, att.media_type,
                                 att.data)
            for rec in reader.iter_metadata():
                w.add_metadata(rec.name, dict(rec.metadata))
            for name, values in (metadata or {}).items():
                w.add_metadata(name, dict(values))
            w.finish()
        tmp.replace(dst_p)
    except RecordingError:
        tmp.unlink(missing_ok=True)
        raise
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"{dst_p}: cannot write the copy: {exc}") from exc
    except _READ_ERRORS as exc:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"{src_p}: corrupt recording: {exc}") from exc
    return dst_p
