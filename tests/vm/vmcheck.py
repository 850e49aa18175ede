"""Host-side readers for the VM tests' evidence: candump logs and MCAP files.

Deliberately independent of ``daq``'s own reading code: recordings are read with the plain mcap
reader and the JSON layout of ``daq/schema.py``, candump logs with a regex over can-utils'
log format, so a bug in the recorder cannot hide behind the same bug in a reader.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from daq.schema import EVENTS_TOPIC, RAW_TOPIC, SIGNALS_PREFIX, SUMMARY_METADATA


@dataclass(frozen=True)
class Frame:
    """A CAN frame as both tools log it; ``t_ns`` is the receive time."""

    t_ns: int
    can_id: int
    extended: bool
    data: bytes
    remote: bool = False

    @property
    def key(self) -> tuple[int, bool, bytes, bool]:
        """Everything but the time: what must match frame by frame."""
        return (self.can_id, self.extended, self.data, self.remote)


# (1797265362.395140) vcan0 12345678#0102   /  321#R  /  321#R5 (remote with a DLC)
_CANDUMP = re.compile(
    r"^\((\d+)\.(\d{6})\)\s+(\S+)\s+([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#(R\d?|[0-9A-Fa-f]*)\s*$")


def parse_candump(path: Path) -> list[Frame]:
    """Frames of a ``candump -l``/``-L`` log; raises on any line it does not understand."""
    frames = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        m = _CANDUMP.match(line)
        if m is None:
            raise ValueError(f"{path}:{n}: not a candump log line: {line!r}")
        sec, usec, _, ident, payload = m.groups()
        remote = payload.startswith("R")
        frames.append(Frame(
            t_ns=int(sec) * 1_000_000_000 + int(usec) * 1000,
            can_id=int(ident, 16),
            extended=len(ident) == 8,
            data=b"" if remote else bytes.fromhex(payload),
            remote=remote,
        ))
    return frames


@dataclass
class Recording:
    """Everything in one MCAP file, decoded as JSON."""

    path: Path
    raw: list[Frame] = field(default_factory=list)
    raw_json: list[dict[str, Any]] = field(default_factory=list)
    raw_log_time_ns: list[int] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    signals: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name

    def events_of(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e.get("kind") == kind]

    @property
    def summary(self) -> dict[str, str]:
        return self.metadata.get(SUMMARY_METADATA, {})


def _ns(ts: Any) -> int:
    return int(ts.seconds) * 10**9 + int(ts.nanos)


def _protobuf_payload(topic: str, m: Any, publish_time_ns: int) -> dict[str, Any]:
    """A format 2 (protobuf) message in the shape of its format 1 JSON: the checks below read
    both. Decoded by mcap-protobuf-support from the file's own schema, not by our reader."""
    d = {f.name: getattr(m, f.name) for f in m.DESCRIPTOR.fields if f.name != "timestamp"}
    t_ns = _ns(m.timestamp)
    if topic == EVENTS_TOPIC:  # foxglove.Log: name = source, file = {"kind", "data"} as JSON
        extra = json.loads(m.file) if m.file else {}
        detail = m.message.split("] ", 1)[1] if "] " in m.message else m.message
        return {"timestamp_ns": t_ns, "kind": extra.get("kind"), "source": m.name, "detail": detail,
                "data": extra.get("data", {})}
    if topic == RAW_TOPIC:
        d["DataBytes"] = list(bytes(d["DataBytes"]))
        d["Dir"] = "Tx" if d.get("Dir") == 1 else "Rx"
        d["timestamp_ns"] = t_ns
        return d
    d["timestamp_ns"] = t_ns  # the sample time; the receive time is the publish time
    d["rx_timestamp_ns"] = publish_time_ns
    return d


def read_recording(path: Path) -> Recording:
    """Read a finished MCAP file with the seeking reader (needs a valid summary section);
    format 1 (JSON) or 2 (protobuf)."""
    rec = Recording(path)
    decoders: dict[int, Any] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None:
                rec.schemas[channel.topic] = schema.name
            if channel.message_encoding == "protobuf":
                if channel.id not in decoders:
                    decoders[channel.id] = DecoderFactory().decoder_for("protobuf", schema)
                payload = _protobuf_payload(channel.topic, decoders[channel.id](message.data),
                                            message.publish_time)
            else:
                payload = json.loads(message.data)
            if channel.topic == RAW_TOPIC:
                rec.raw_json.append(payload)
                rec.raw_log_time_ns.append(message.log_time)
                rec.raw.append(Frame(
                    t_ns=int(payload["timestamp_ns"]),
                    can_id=int(payload["ID"]),
                    extended=bool(payload["IDE"]),
                    data=bytes(payload["DataBytes"]),
                    remote=bool(payload.get("RTR", False)),
                ))
            elif channel.topic == EVENTS_TOPIC:
                rec.events.append(payload)
            elif channel.topic.startswith(SIGNALS_PREFIX):
                rec.signals.setdefault(channel.topic[len(SIGNALS_PREFIX):], []).append(payload)
        for meta in reader.iter_metadata():
            rec.metadata[meta.name] = dict(meta.metadata)
        for att in reader.iter_attachments():
            rec.attachments[att.name] = bytes(att.data)
    return rec


def percentile(values: list[float], q: float) -> float:
    """Nearest-rank percentile (no numpy needed for a handful of numbers)."""
    if not values:
        raise ValueError("percentile of nothing")
    s = sorted(values)
    k = min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))
    return s[k]
