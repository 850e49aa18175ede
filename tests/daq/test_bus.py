"""Bus access: python-can CLI options, config files, virtual bus, socketcan where present."""

from __future__ import annotations

import argparse
import os
import shutil
import socket
from pathlib import Path

import can
import pytest

from daq.bus import BusConfig, RigBus, RxMessage, add_bus_arguments, bus_config_from_args, open_bus
from daq.errors import BusError, ConfigError


def _parse(argv: list[str]) -> BusConfig:
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    return bus_config_from_args(p.parse_args(argv))


def test_cli_options_like_python_can() -> None:
    cfg = _parse(["-i", "socketcan", "-c", "vcan0", "-b", "1000000"]).resolve()
    assert cfg["interface"] == "socketcan" and cfg["channel"] == "vcan0"
    assert cfg["bitrate"] == 1_000_000
    # rig defaults when nothing is given
    dflt = _parse([]).resolve()
    assert dflt["interface"] == "socketcan" and dflt["channel"] == "vcan0"
    kw = _parse(["-i", "virtual", "-c", "x", "--bus-kwargs", "receive_own_messages=True"])
    assert kw.resolve()["receive_own_messages"] is True


def test_config_file_with_overrides(tmp_path: Path) -> None:
    conf = tmp_path / "can.ini"
    conf.write_text("[default]\ninterface = virtual\nchannel = fromfile\nbitrate = 500000\n"
                    "[rig]\ninterface = socketcan\nchannel = can1\n")
    got = _parse(["--config", str(conf)]).resolve()
    assert (got["interface"], got["channel"], got["bitrate"]) == ("virtual", "fromfile", 500000)
    got = _parse(["--config", str(conf), "-c", "cli"]).resolve()
    assert got["channel"] == "cli"
    got = _parse(["--config", str(conf), "--config-section", "rig"]).resolve()
    assert (got["interface"], got["channel"]) == ("socketcan", "can1")
    with pytest.raises(ConfigError, match=r"nope\.ini"):
        _parse(["--config", str(tmp_path / "nope.ini")]).resolve()
    with pytest.raises(ConfigError, match="no \\[other\\] section"):
        _parse(["--config", str(conf), "--config-section", "other"]).resolve()


def test_virtual_bus_round_trip(vchannel: str) -> None:
    with open_bus(interface="virtual", channel=vchannel) as a, \
            RigBus(BusConfig(interface="virtual", channel=vchannel)) as b:
        assert b.recv(0.01) is None
        a.send(can.Message(arbitration_id=0x110, data=b"\x01\x02", is_extended_id=False))
        got = b.recv(1.0)
        assert got is not None and got.arbitration_id == 0x110 and bytes(got.data) == b"\x01\x02"
        assert b.rx_overflows is None and not b.rx_overflow_available  # "not available"
        assert b.poll_events() == []
    b.close()  # safe twice
    with pytest.raises(BusError, match="closed"):
        b.recv(0.0)


def test_unopenable_bus_is_a_bus_error() -> None:
    with pytest.raises(BusError, match="nonexistent-can-xyz"):
        RigBus(BusConfig(interface="socketcan", channel="nonexistent-can-xyz"))


@pytest.mark.skipif(not (hasattr(socket, "AF_CAN") and os.path.exists("/sys/class/net/vcan0")),
                    reason="needs a vcan0 interface (runs inside tools/vcan-vm)")
def test_socketcan_receive_path_with_overflow_counter() -> None:
    with RigBus(BusConfig(interface="socketcan", channel="vcan0")) as rx, \
            RigBus(BusConfig(interface="socketcan", channel="vcan0")) as tx:
        assert rx.rx_overflow_available and rx.rx_overflows == 0
        sent = [can.Message(arbitration_id=0x100 + k, data=bytes([k] * 8), is_extended_id=False)
                for k in range(20)]
        for m in sent:
            tx.send(m)
        got = [rx.recv(1.0) for _ in sent]
        assert [(m.arbitration_id, bytes(m.data)) for m in got if m] == [
            (m.arbitration_id, bytes(m.data)) for m in sent]
        assert all(m is not None and m.channel == "vcan0" for m in got)
        # the exact kernel receive time rides along in integer ns
        assert all(isinstance(m, RxMessage) and abs(m.t_ns - m.timestamp * 1e9) < 1000
                   for m in got)
        assert rx.rcvbuf_granted is not None and rx.rcvbuf_granted >= 4 * 1024 * 1024


@pytest.mark.skipif(not (hasattr(socket, "AF_CAN") and os.path.exists("/sys/class/net/vcan0")
                         and shutil.which("cangen")),
                    reason="needs vcan0 and can-utils (runs inside tools/vcan-vm)")
@pytest.mark.parametrize(("rcvbuf", "lossless"), [(None, False), (8 * 1024 * 1024, True)])
def test_socketcan_queue_overflow_is_counted(rcvbuf: int | None, lossless: bool) -> None:
    """A 3000-frame burst into an unread socket: the default queue overflows (and the kernel
    says by how much), the enlarged one does not."""
    import subprocess

    with RigBus(BusConfig(interface="socketcan", channel="vcan0"), rcvbuf_bytes=rcvbuf) as rx:
        subprocess.run(["cangen", "vcan0", "-g", "0", "-n", "3000", "-I", "123", "-L", "8"],
                       check=True)
        n = 0
        while rx.recv(0.3) is not None:
            n += 1
        # the drop count rides on the next frame the kernel queues
        subprocess.run(["cangen", "vcan0", "-n", "1", "-I", "124", "-L", "8"], check=True)
        while rx.recv(0.5) is not None:
            n += 1
        kinds = [e.kind for e in rx.poll_events()]
        if lossless:
            assert n == 3001 and rx.rx_overflows == 0 and kinds == []
        else:
            assert rx.rx_overflows is not None and rx.rx_overflows > 0
            assert n + rx.rx_overflows == 3001 and kinds == ["rx_overflow"]


@pytest.mark.skipif(not (hasattr(socket, "AF_CAN") and os.path.exists("/sys/class/net/vcan0")
                         and os.geteuid() == 0),
                    reason="needs vcan0 and root (runs inside tools/vcan-vm)")
def test_socketcan_link_down_and_up_is_survived() -> None:
    import subprocess
    import time

    with RigBus(BusConfig(interface="socketcan", channel="vcan0")) as rx, \
            RigBus(BusConfig(interface="socketcan", channel="vcan0")) as tx:
        tx.send(can.Message(arbitration_id=0x1, data=b"\x01", is_extended_id=False))
        assert rx.recv(1.0) is not None
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)
        try:
            deadline = time.monotonic() + 5
            kinds: list[str] = []
            while "bus_down" not in kinds and time.monotonic() < deadline:
                assert rx.recv(0.1) is None
                kinds += [e.kind for e in rx.poll_events()]
            assert kinds == ["bus_down"]
        finally:
            subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
        deadline = time.monotonic() + 5
        while "bus_up" not in kinds and time.monotonic() < deadline:
            rx.recv(0.1)
            kinds += [e.kind for e in rx.poll_events()]
        assert kinds == ["bus_down", "bus_up"]
        tx.send(can.Message(arbitration_id=0x2, data=b"\x02", is_extended_id=False))
        got = rx.recv(2.0)
        assert got is not None and got.arbitration_id == 0x2
