"""Shared helpers for the DAQ tests: frames crafted with cantools, unique virtual channels."""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from daq.schema import DEFAULT_DBC

_CHANNELS = itertools.count()

STRAIN_ZERO = {"output_shaft_mV": 0.0, "axle_left_mV": 0.0, "axle_right_mV": 0.0,
               "overload_output_shaft": 0, "overload_axle_left": 0, "overload_axle_right": 0}
ACCEL_ZERO = {"bar_left_m_per_s2": 0.0, "bar_right_m_per_s2": 0.0,
              "pinion_tangential_m_per_s2": 0.0, "clipped_bar_left": 0, "clipped_bar_right": 0,
              "clipped_pinion": 0}
STATUS_HOLD = {"magnet_left": 1, "magnet_right": 1, "test_state": 2, "mass_left_kg": 10.0,
               "mass_right_kg": 12.5, "test_id": 42, "arm_length_m": 0.5}
ZERO = {"STRAIN": STRAIN_ZERO, "ACCEL": ACCEL_ZERO, "RIG_STATUS": STATUS_HOLD}

MakeFrame = Callable[..., can.Message]


@pytest.fixture(scope="session")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DEFAULT_DBC))


@pytest.fixture(scope="session")
def make_frame(db: cantools.database.can.Database) -> MakeFrame:
    """``make_frame("STRAIN", t_s, counter, axle_left_mV=1.0)`` -> an encoded can.Message."""

    def _make(name: str, t_s: float, counter: int, channel: str = "vcan0",
              **values: Any) -> can.Message:
        msg = db.get_message_by_name(name)
        vals = {**ZERO[name], **values, "counter": counter % 256}
        return can.Message(timestamp=t_s, arbitration_id=msg.frame_id, data=msg.encode(vals),
                           is_extended_id=False, channel=channel)

    return _make


@pytest.fixture
def vchannel() -> str:
    """A virtual-bus channel name no other test uses."""
    return f"daqtest-{os.getpid()}-{next(_CHANNELS)}"


@pytest.fixture
def rerun_env(tmp_path: Path) -> Iterator[dict[str, str]]:
    env = dict(os.environ)
    env.update(XDG_CONFIG_HOME=str(tmp_path / "xdg-config"),
               XDG_DATA_HOME=str(tmp_path / "xdg-data"), RERUN_ANALYTICS="0")
    yield env


REPO = Path(__file__).resolve().parents[2]
FEED_AND_RECORD = Path(__file__).with_name("feed_and_record.py")
