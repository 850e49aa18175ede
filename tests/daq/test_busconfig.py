"""The bus from python-can's own configuration when no -i is given, as python -m can.logger
takes it (environment, ~/.canrc), and --filter on the receive side; real virtual buses."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from daq.bus import BusConfig, RigBus, bus_config_from_args
from daq.errors import ConfigError
from rigtwin.commands import record as record_cmd


@pytest.fixture
def no_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No python-can configuration at all: an empty HOME, no CAN_* variables."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    return home


def test_rig_default_without_any_python_can_config(no_config: Path) -> None:
    cfg = BusConfig().resolve()
    assert (cfg["interface"], cfg["channel"]) == ("socketcan", "vcan0")


def test_environment_names_the_bus_and_options_override_it(
        no_config: Path, monkeypatch: pytest.MonkeyPatch, vchannel: str) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", vchannel)
    monkeypatch.setenv("CAN_BITRATE", "500000")
    ns = record_cmd.build_parser().parse_args(["-o", "x.mcap", "--filter", "110:7FF"])
    with RigBus(bus_config_from_args(ns)) as bus, \
            can.Bus(interface="virtual", channel=vchannel) as tx:
        assert bus.channel_info == f"virtual:{vchannel}"
        for i in (0x110, 0x111, 0x110):
            tx.send(can.Message(arbitration_id=i, data=[i & 0xFF], is_extended_id=False))
        got = [m.arbitration_id for m in iter(lambda: bus.recv(0.05), None)]
    assert got == [0x110, 0x110]  # the filter, on the bus the environment named
    assert BusConfig(channel="other").resolve()["channel"] == "other"
    assert BusConfig(interface="socketcan").resolve()["channel"] == "vcan0"  # -i: no config
    assert BusConfig().resolve()["bitrate"] == 500000


def test_canrc_names_the_bus(no_config: Path, vchannel: str) -> None:
    (no_config / ".canrc").write_text(f"[default]\ninterface = virtual\nchannel = {vchannel}\n")
    cfg = BusConfig().resolve()
    assert (cfg["interface"], cfg["channel"]) == ("virtual", vchannel)


def test_inverse_filter_off_socketcan_is_applied_by_recv(no_config: Path, vchannel: str) -> None:
    from daq.canfilter import parse_filters

    cfg = BusConfig(interface="virtual", channel=vchannel, filters=parse_filters("110~7FF"))
    with RigBus(cfg) as bus, can.Bus(interface="virtual", channel=vchannel) as tx:
        for i in (0x110, 0x111, 0x112):
            tx.send(can.Message(arbitration_id=i, data=[1], is_extended_id=False))
        got = [m.arbitration_id for _ in range(3) if (m := bus.recv(0.05)) is not None]
    assert got == [0x111, 0x112]


def test_a_bad_configured_interface_is_named(no_config: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "nosuchbus")
    with pytest.raises(ConfigError, match=r"CAN_INTERFACE.*'nosuchbus'"):
        BusConfig().resolve()
