"""Data acquisition: CAN bus access, DBC decoding, triggered MCAP recording, play
(frames back on a bus), CAN logs in any python-can format (read, import, export). The
emulator is the top-level ``emulator`` package.

Imports nothing of twin, emulator or rigtwin."""

from daq.errors import DaqError

__all__ = ["DaqError"]
