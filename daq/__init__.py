"""Data acquisition: CAN bus access, DBC decoding, triggered MCAP recording, replay, emulation."""

from daq.errors import DaqError

__all__ = ["DaqError"]
