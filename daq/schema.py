"""MCAP layout of a rig recording: topics, schemas, the raw-frame and event records.

This module is the contract between the recorder (writes), replay/recover/export/info (read)
and the twin's replay (reads decoded signals). Change it only together with all of them.

Format versions
---------------
Version 2 (the recorder writes it; ``format_version`` = 2 in ``rigtwin.test`` metadata) has the
same topics, attachments and metadata as version 1 below, with protobuf messages (schemas in
:mod:`daq.proto.schemas`, each schema record a ``FileDescriptorSet``):
``/can/raw`` ``rigtwin.CanDataFrame`` (the same ASAM fields, ``timestamp`` a
``google.protobuf.Timestamp``, ``Dir`` an enum), ``/signals/<MESSAGE>``
``rigtwin.signals.<MESSAGE>`` (``timestamp`` = sample time, one double per DBC signal, the
counter signal included; the receive time is the MCAP publish_time), ``/events``
``foxglove.Log`` (name = source, message = ``[kind] detail``, file = JSON of kind and data).
Format 2 has two layouts (``layout`` in ``rigtwin.test``; absent = ``per-sample``): the above,
one MCAP message per frame and per sample, and ``batched`` (:mod:`daq.proto.batch`): the same
topics with one message per 50 ms window, ``rigtwin.CanDataFrameBatch`` (parallel arrays of
the ASAM fields) and ``rigtwin.signalbatch.<MESSAGE>`` (a time array, one array per signal).
Version 1 (JSON) is read everywhere and converted by ``rigtwin upgrade``.

Version 1 layout
----------------
``/can/raw``            every received frame, schema ``rigtwin.CanDataFrame`` (ASAM MDF4
                        CAN_DataFrame field names) + ``timestamp_ns``; log_time = publish_time
                        = receive time in ns.
``/signals/<MESSAGE>``  decoded physical values of one DBC message per sample, schema
                        ``rigtwin.signals.<MESSAGE>``; fields ``timestamp_ns`` (sample time from
                        counter and node rate), ``rx_timestamp_ns``, ``counter`` and one number per
                        signal named as in the DBC; log_time = sample time, publish_time = receive.
``/events``             trigger, release, dropped-frame gaps, bus errors, undecodable frames;
                        schema ``rigtwin.Event``: ``timestamp_ns``, ``kind``, ``source``, ``detail``
                        (free text), ``data`` (object).
Attachments             ``rig.dbc`` (text/plain), ``test-config.json`` (application/json).
Metadata                ``rigtwin.test``: test id, experiment, masses, operator, software version;
                        ``rigtwin.summary``: frames, drops per message, trigger time, duration.
"""

from __future__ import annotations

import importlib.resources
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

RAW_TOPIC = "/can/raw"
EVENTS_TOPIC = "/events"
SIGNALS_PREFIX = "/signals/"
RAW_SCHEMA_NAME = "rigtwin.CanDataFrame"
EVENT_SCHEMA_NAME = "rigtwin.Event"
SIGNAL_SCHEMA_PREFIX = "rigtwin.signals."
LOG_SCHEMA_NAME = "foxglove.Log"  # v2 events
RAW_BATCH_SCHEMA_NAME = "rigtwin.CanDataFrameBatch"  # v2, batched layout (daq.proto.batch)
SIGNAL_BATCH_SCHEMA_PREFIX = "rigtwin.signalbatch."
LAYOUT_KEY = "layout"  # in the rigtwin.test metadata of format 2 files: one of LAYOUTS
LAYOUTS = ("per-sample", "batched")
DEFAULT_LAYOUT = "per-sample"
FORMAT_VERSION = 2  # what the recorder writes
FORMAT_KEY = "format_version"  # in the rigtwin.test metadata; absent in version 1 files
DBC_ATTACHMENT = "rig.dbc"
CONFIG_ATTACHMENT = "test-config.json"
TEST_METADATA = "rigtwin.test"
SUMMARY_METADATA = "rigtwin.summary"

_SOURCE_DBC = Path(__file__).resolve().parent.parent / "dbc" / "rig.dbc"


def _shipped_dbc() -> Path:
    """The installed DBC (package data of ``daq.dbc``, from the top-level dbc/ folder); in a
    source tree that was never installed (only on sys.path) the file beside ``daq/``."""
    try:
        path = Path(str(importlib.resources.files("daq.dbc") / "rig.dbc"))
    except ModuleNotFoundError:
        return _SOURCE_DBC
    return path if path.is_file() else _SOURCE_DBC


DEFAULT_DBC = _shipped_dbc()

RAW_SCHEMA: dict[str, Any] = {
    "title": RAW_SCHEMA_NAME,
    "description": "One classic or FD CAN frame as received, ASAM MDF4 CAN_DataFrame fields.",
    "type": "object",
    "properties": {
        "timestamp_ns": {"type": "integer", "description": "receive time, ns since the epoch"},
        "BusChannel": {"type": "string", "description": "interface channel, e.g. vcan0"},
        "ID": {"type": "integer", "description": "arbitration id without the IDE bit"},
        "IDE": {"type": "boolean", "description": "extended (29-bit) identifier"},
        "DLC": {"type": "integer", "description": "data length code as on the wire"},
        "DataLength": {"type": "integer", "description": "number of data bytes"},
        "DataBytes": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
        "Dir": {"type": "string", "enum": ["Rx", "Tx"]},
        "EDL": {"type": "boolean", "description": "CAN FD frame (extended data length)"},
        "BRS": {"type": "boolean", "description": "CAN FD bit rate switch"},
        "ESI": {"type": "boolean", "description": "CAN FD error state indicator"},
        "RTR": {"type": "boolean", "description": "remote frame"},
        "ErrorFrame": {"type": "boolean", "description": "error frame"},
    },
    "required": ["timestamp_ns", "BusChannel", "ID", "IDE", "DLC", "DataLength", "DataBytes"],
}

EVENT_SCHEMA: dict[str, Any] = {
    "title": EVENT_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "timestamp_ns": {"type": "integer"},
        "kind": {
            "type": "string",
            "enum": [
                "trigger", "release", "gap", "bus_error", "bus_down", "bus_up",
                "unknown_id", "bad_length", "rx_overflow", "start", "stop", "note",
            ],
        },
        "source": {"type": "string", "description": "message, signal or component at the origin"},
        "detail": {"type": "string"},
        "data": {"type": "object"},
    },
    "required": ["timestamp_ns", "kind"],
}


@dataclass(frozen=True)
class Event:
    """One record of the ``/events`` channel (either format)."""

    t_ns: int
    kind: str
    source: str = ""
    detail: str = ""
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RawFrame:
    """A CAN frame as stored on ``/can/raw``; ``t_ns`` is the receive time in integer ns."""

    t_ns: int
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    channel: str = ""
    dlc: int | None = None
    is_rx: bool = True
    is_fd: bool = False
    bitrate_switch: bool = False
    error_state_indicator: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False

    def to_json(self) -> bytes:
        return json.dumps(
            {
                "timestamp_ns": self.t_ns,
                "BusChannel": self.channel,
                "ID": self.arbitration_id,
                "IDE": self.is_extended_id,
                "DLC": len(self.data) if self.dlc is None else self.dlc,
                "DataLength": len(self.data),
                "DataBytes": list(self.data),
                "Dir": "Rx" if self.is_rx else "Tx",
                "EDL": self.is_fd,
                "BRS": self.bitrate_switch,
                "ESI": self.error_state_indicator,
                "RTR": self.is_remote_frame,
                "ErrorFrame": self.is_error_frame,
            },
            separators=(",", ":"),
        ).encode()

    @classmethod
    def from_json(cls, payload: bytes | str) -> RawFrame:
        d = json.loads(payload)
        return cls(
            t_ns=int(d["timestamp_ns"]),
            arbitration_id=int(d["ID"]),
            data=bytes(d["DataBytes"]),
            is_extended_id=bool(d.get("IDE", False)),
            channel=str(d.get("BusChannel", "")),
            dlc=int(d["DLC"]) if "DLC" in d else None,
            is_rx=d.get("Dir", "Rx") == "Rx",
            is_fd=bool(d.get("EDL", False)),
            bitrate_switch=bool(d.get("BRS", False)),
            error_state_indicator=bool(d.get("ESI", False)),
            is_remote_frame=bool(d.get("RTR", False)),
            is_error_frame=bool(d.get("ErrorFrame", False)),
        )


def signal_topic(message_name: str) -> str:
    return SIGNALS_PREFIX + message_name


def signal_schema(message_name: str, signals: dict[str, str]) -> dict[str, Any]:
    """JSON schema of a decoded-signal channel; ``signals`` maps signal name -> unit."""
    props: dict[str, Any] = {
        "timestamp_ns": {"type": "integer", "description": "sample time, ns since the epoch"},
        "rx_timestamp_ns": {"type": "integer", "description": "frame receive time"},
        "counter": {"type": "integer"},
    }
    for name, unit in signals.items():
        props[name] = {"type": "number", "description": unit}
    return {
        "title": SIGNAL_SCHEMA_PREFIX + message_name,
        "type": "object",
        "properties": props,
        "required": ["timestamp_ns", *signals],
    }
