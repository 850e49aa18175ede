"""Descriptors of the v2 messages, built with ``descriptor_pb2`` into a private pool.

Field names of the raw frame follow ASAM MDF4 ``CAN_DataFrame``; a decoded-signal message has
one ``double`` per DBC signal (DBC names) and the sample time; events use Foxglove's
well-known ``foxglove.Log`` exactly, so its log panel shows them. All timestamps are
``google.protobuf.Timestamp`` (seconds + nanos: JavaScript readers cannot hold integer ns).

Field numbers are part of the format: never renumber. A signal message numbers its signals
from 2 in DBC order (the DBC travels with the file as an attachment and in the schema).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

from daq.schema import LOG_SCHEMA_NAME, RAW_SCHEMA_NAME, SIGNAL_SCHEMA_PREFIX

__all__ = ["LOG_SCHEMA_NAME", "RAW_SCHEMA_NAME", "SIGNAL_PACKAGE", "SignalSpec", "descriptor_set",
           "log_file", "message_class", "raw_file", "signal_file", "spec_from_descriptor"]

SIGNAL_PACKAGE = SIGNAL_SCHEMA_PREFIX.rstrip(".")

_F = descriptor_pb2.FieldDescriptorProto
_TS = ".google.protobuf.Timestamp"

#: (name, number, type) of rigtwin.CanDataFrame; Dir is an enum Rx=0 / Tx=1
RAW_FIELDS: tuple[tuple[str, int, int], ...] = (
    ("timestamp", 1, _F.TYPE_MESSAGE),
    ("BusChannel", 2, _F.TYPE_STRING),
    ("ID", 3, _F.TYPE_UINT32),
    ("IDE", 4, _F.TYPE_BOOL),
    ("DLC", 5, _F.TYPE_UINT32),
    ("DataLength", 6, _F.TYPE_UINT32),
    ("DataBytes", 7, _F.TYPE_BYTES),
    ("Dir", 8, _F.TYPE_ENUM),
    ("EDL", 9, _F.TYPE_BOOL),
    ("BRS", 10, _F.TYPE_BOOL),
    ("ESI", 11, _F.TYPE_BOOL),
    ("RTR", 12, _F.TYPE_BOOL),
    ("ErrorFrame", 13, _F.TYPE_BOOL),
)

#: foxglove.Log levels (https://docs.foxglove.dev/docs/visualization/message-schemas/log)
LOG_LEVELS = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}


@dataclass(frozen=True)
class SignalSpec:
    """One decoded-signal message type: the DBC message name and its signals in DBC order."""

    message: str
    signals: tuple[str, ...]
    units: tuple[str, ...]

    @property
    def full_name(self) -> str:
        return f"{SIGNAL_PACKAGE}.{self.message}"


def _field(msg: descriptor_pb2.DescriptorProto, name: str, number: int, ftype: int,
           type_name: str = "") -> None:
    f = msg.field.add(name=name, number=number, type=ftype, label=_F.LABEL_OPTIONAL)
    if type_name:
        f.type_name = type_name


def _ts_dep(fdp: descriptor_pb2.FileDescriptorProto) -> None:
    fdp.dependency.append("google/protobuf/timestamp.proto")


def frame_message_file(message: str) -> tuple[descriptor_pb2.FileDescriptorProto,
                                               descriptor_pb2.DescriptorProto]:
    """The file ``rigtwin/<message>.proto`` with one message of that name, its ``Direction``
    enum (Rx 0, Tx 1) and the Timestamp dependency: the start of both CAN frame schemas."""
    fdp = descriptor_pb2.FileDescriptorProto(name=f"rigtwin/{message}.proto",
                                             package="rigtwin", syntax="proto3")
    _ts_dep(fdp)
    m = fdp.message_type.add(name=message)
    e = m.enum_type.add(name="Direction")
    e.value.add(name="Rx", number=0)
    e.value.add(name="Tx", number=1)
    return fdp, m


def raw_file() -> descriptor_pb2.FileDescriptorProto:
    fdp, m = frame_message_file("CanDataFrame")
    for name, number, ftype in RAW_FIELDS:
        tn = _TS if ftype == _F.TYPE_MESSAGE else \
            ".rigtwin.CanDataFrame.Direction" if ftype == _F.TYPE_ENUM else ""
        _field(m, name, number, ftype, tn)
    return fdp


def log_file() -> descriptor_pb2.FileDescriptorProto:
    """``foxglove.Log`` as Foxglove publishes it (foxglove/schemas, Log.proto)."""
    fdp = descriptor_pb2.FileDescriptorProto(name="foxglove/Log.proto", package="foxglove",
                                             syntax="proto3")
    _ts_dep(fdp)
    m = fdp.message_type.add(name="Log")
    e = m.enum_type.add(name="Level")
    for name, number in LOG_LEVELS.items():
        e.value.add(name=name, number=number)
    _field(m, "timestamp", 1, _F.TYPE_MESSAGE, _TS)
    _field(m, "level", 2, _F.TYPE_ENUM, ".foxglove.Log.Level")
    _field(m, "message", 3, _F.TYPE_STRING)
    _field(m, "name", 4, _F.TYPE_STRING)
    _field(m, "file", 5, _F.TYPE_STRING)
    _field(m, "line", 6, _F.TYPE_FIXED32)
    return fdp


def signal_file(spec: SignalSpec) -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(name=f"rigtwin/signals/{spec.message}.proto",
                                             package=SIGNAL_PACKAGE, syntax="proto3")
    _ts_dep(fdp)
    m = fdp.message_type.add(name=spec.message)
    _field(m, "timestamp", 1, _F.TYPE_MESSAGE, _TS)
    for i, name in enumerate(spec.signals):
        _field(m, name, i + 2, _F.TYPE_DOUBLE)
    return fdp


def _ts_file() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(fdp)
    return fdp


def descriptor_set(fdp: descriptor_pb2.FileDescriptorProto) -> bytes:
    """The serialized ``FileDescriptorSet`` of one schema: Timestamp first, then the file."""
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(_ts_file())
    fds.file.append(fdp)
    return fds.SerializeToString()


def message_class(schema_name: str, fds_bytes: bytes) -> Any:
    """The Python message class of ``schema_name`` from a schema record's FileDescriptorSet
    (its own pool: two recordings may define the same signal message differently)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def spec_from_descriptor(schema_name: str, fds_bytes: bytes) -> SignalSpec:
    """The :class:`SignalSpec` a signal schema describes (its double fields by number)."""
    desc = message_class(schema_name, fds_bytes).DESCRIPTOR
    fields = sorted((f for f in desc.fields if f.type == _F.TYPE_DOUBLE),
                    key=lambda f: f.number)
    return SignalSpec(schema_name.rsplit(".", 1)[-1], tuple(f.name for f in fields),
                      ("",) * len(fields))
