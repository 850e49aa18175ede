"""Protobuf schemas of recording format v2, built at runtime (no protoc, no generated code).

:mod:`daq.proto.schemas` builds the descriptors (raw frames, ``foxglove.Log`` events, one
message type per DBC message) and the ``FileDescriptorSet`` an MCAP schema record carries;
:mod:`daq.proto.wire` encodes and decodes the rig's messages by hand on the hot paths.
"""
