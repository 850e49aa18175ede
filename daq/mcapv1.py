"""Recording format version 1: JSON messages (written until format 2; read everywhere).

Encoders (the recorder writes v1 only when asked, e.g. for the format benchmark) and the
decoders :class:`daq.mcapio.McapSource` uses for a channel with ``json`` encoding.
"""

from __future__ import annotations

import json
from typing import Any

import can

from daq.codec import Codec, CodecEvent, DecodedSample
from daq.schema import Event, RawFrame

_B = ("false", "true")
_CHANNEL_JSON: dict[str, str] = {}

# an item waiting for a sink: (topic index, log_time, publish_time, payload)
Item = tuple[int, int, int, bytes]


def raw_frame_json(msg: can.Message, t_ns: int, channel: str) -> bytes:
    """Encode a frame as ``rigtwin.CanDataFrame`` JSON; same content as ``RawFrame.to_json``.

    Hand-formatted: about twice as fast as ``json.dumps`` on a dict, and this runs per frame.
    """
    chan = _CHANNEL_JSON.get(channel)
    if chan is None:
        chan = _CHANNEL_JSON[channel] = json.dumps(channel)
    data = msg.data
    n = len(data)
    dlc = can.util.len2dlc(n) if msg.is_fd else (msg.dlc if msg.dlc is not None else n)
    return (
        f'{{"timestamp_ns":{t_ns},"BusChannel":{chan},"ID":{msg.arbitration_id},'
        f'"IDE":{_B[msg.is_extended_id]},"DLC":{dlc},"DataLength":{n},'
        f'"DataBytes":[{",".join(map(str, data))}],"Dir":"{"Rx" if msg.is_rx else "Tx"}",'
        f'"EDL":{_B[msg.is_fd]},"BRS":{_B[msg.bitrate_switch]},'
        f'"ESI":{_B[msg.error_state_indicator]},"RTR":{_B[msg.is_remote_frame]},'
        f'"ErrorFrame":{_B[msg.is_error_frame]}}}'
    ).encode()


class JsonSampleEncoder:
    """JSON of one decoded-signal message with a %-template per DBC message.

    Valid JSON as long as every value is finite, which holds for integer-coded signals; a
    message with IEEE float signals is encoded with ``json.dumps`` instead.
    """

    def __init__(self, codec: Codec, first_topic: int) -> None:
        self._by_name: dict[str, tuple[int, str | None, tuple[str, ...]]] = {}
        for i, (name, info) in enumerate(codec.messages.items()):
            sigs = tuple(s for s in info.units if s != info.counter_signal)
            msg = codec.db.get_message_by_name(name)
            plain = not any(s.is_float for s in msg.signals)
            tmpl = ('{"timestamp_ns":%d,"rx_timestamp_ns":%d,"counter":%d'
                    + "".join(f',"{s}":%r' for s in sigs) + "}") if plain else None
            self._by_name[name] = (first_topic + i, tmpl, sigs)

    def encode(self, s: DecodedSample) -> Item:
        topic, tmpl, sigs = self._by_name[s.message]
        v = s.values
        if tmpl is not None and s.counter is not None:
            payload = (tmpl % (s.t_ns, s.rx_t_ns, s.counter, *[v[k] for k in sigs])).encode()
        else:
            payload = json.dumps(
                {"timestamp_ns": s.t_ns, "rx_timestamp_ns": s.rx_t_ns, "counter": s.counter,
                 **v},
                separators=(",", ":"),
            ).encode()
        return (topic, s.t_ns, s.rx_t_ns, payload)


def event_json(ev: CodecEvent | Event) -> bytes:
    return json.dumps(
        {"timestamp_ns": ev.t_ns, "kind": ev.kind, "source": ev.source, "detail": ev.detail,
         "data": ev.data},
        separators=(",", ":"),
    ).encode()


# ----------------------------------------------------------------------------- decoding
def frame(payload: bytes) -> RawFrame:
    return RawFrame.from_json(payload)


def bus_frame(payload: bytes) -> tuple[int, can.Message]:
    """``(t_ns, message)`` straight from the JSON: half the cost of a RawFrame plus a
    conversion, which is what lets ``play`` decode on the fly at twice real time."""
    d = json.loads(payload)
    data = bytes(d["DataBytes"])
    return int(d["timestamp_ns"]), can.Message(
        arbitration_id=int(d["ID"]), data=data, is_extended_id=bool(d.get("IDE", False)),
        dlc=int(d["DLC"]) if "DLC" in d else len(data),
        is_fd=bool(d.get("EDL", False)), bitrate_switch=bool(d.get("BRS", False)),
        error_state_indicator=bool(d.get("ESI", False)),
        is_remote_frame=bool(d.get("RTR", False)),
        is_error_frame=bool(d.get("ErrorFrame", False)), check=False)


_SKIP = ("timestamp_ns", "rx_timestamp_ns")


def sample(message: str, payload: bytes) -> DecodedSample:
    d = json.loads(payload)
    t_ns = int(d["timestamp_ns"])
    counter = d.get("counter", 0)
    if counter is None:
        del d["counter"]  # a message without a counter signal
    return DecodedSample(
        message=message, t_ns=t_ns, rx_t_ns=int(d.get("rx_timestamp_ns", t_ns)),
        counter=None if counter is None else int(counter),
        values={k: v for k, v in d.items() if k not in _SKIP},
    )


def event(payload: bytes) -> Event:
    d = json.loads(payload)
    return Event(int(d["timestamp_ns"]), str(d["kind"]), str(d.get("source", "")),
                 str(d.get("detail", "")), dict(d.get("data") or {}))


def signal_names(schema: dict[str, Any]) -> tuple[str, ...]:
    """The DBC signals of a v1 signal schema, in schema order: every number property (the
    counter is one when it is a DBC signal; the bookkeeping ``counter`` is an integer)."""
    props = schema.get("properties", {})
    return tuple(k for k, v in props.items() if k not in _SKIP and v.get("type") == "number")
