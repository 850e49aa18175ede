"""Loading a DBC for the codec: strict, every failure a :class:`DbcError` naming the file, and
the node rate of a message from its ``SampleRateHz`` / ``GenMsgCycleTime`` attribute.
Re-exported by :mod:`daq.codec`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cantools
import cantools.database

from daq.errors import DbcError
from daq.schema import DEFAULT_DBC

__all__ = ["load_dbc"]


def load_dbc(path: str | Path = DEFAULT_DBC) -> cantools.database.can.Database:
    """Load a DBC in strict mode; every failure is a :class:`DbcError` naming the file."""
    path = Path(path)
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except FileNotFoundError as exc:
        raise DbcError(f"{path}: DBC file not found") from exc
    except Exception as exc:  # cantools raises many unrelated types for a bad file
        raise DbcError(f"{path}: cannot load DBC: {exc}") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise DbcError(f"{path}: not a CAN database")
    for msg in db.messages:  # a value the codec would turn into NaN or a rate of 0 or inf
        for sig in msg.signals:
            if not (math.isfinite(sig.scale) and math.isfinite(sig.offset) and sig.scale):
                raise DbcError(f"{path}: signal {msg.name}.{sig.name}: scale {sig.scale} and "
                               f"offset {sig.offset} must be finite, the scale non-zero")
        try:
            rate = _message_rate_hz(msg)
        except (OverflowError, ValueError, TypeError, ZeroDivisionError) as exc:
            raise DbcError(f"{path}: message {msg.name}: bad SampleRateHz/GenMsgCycleTime "
                           f"attribute: {exc}") from exc
        if rate is not None and not (math.isfinite(rate) and 0 < rate <= 1e6):
            raise DbcError(f"{path}: message {msg.name}: sample rate {rate} Hz from its "
                           "SampleRateHz/GenMsgCycleTime attribute is not in (0, 1e6]")
    return db


def _message_rate_hz(msg: Any) -> float | None:
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    if "SampleRateHz" in attrs:
        return float(attrs["SampleRateHz"].value)
    if "GenMsgCycleTime" in attrs and attrs["GenMsgCycleTime"].value:
        return 1000.0 / float(attrs["GenMsgCycleTime"].value)
    return None
