"""Open any python-can interface the way python-can's own CLI does, and watch the bus health.

``-i socketcan -c vcan0 -b 1000000`` or a python-can config file (``--config FILE``, the
``[default]`` section or ``--config-section``). Without ``-i`` (and no ``--config``) the bus comes
from python-can's own configuration as ``python -m can.logger`` takes it: ``can.rc``, the
``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE`` environment, ``~/.canrc`` and the other
files python-can reads (``can.ini`` on Windows)
(:func:`python_can_config`); only when that names no interface is ``socketcan``/``vcan0`` (the
rig default) used. ``virtual`` serves tests and the demo. ``--filter`` (python-can's
``can_id:can_mask``, ``~`` inverts) goes to the kernel on socketcan, else to python-can's
software filter; an inverse filter on another interface is applied by :meth:`RigBus.recv`.

On socketcan the receive path is our own ``recvmsg`` on python-can's raw socket, because
python-can reads only the timestamp from the ancillary data: with ``SO_RXQ_OVFL`` enabled the
kernel also reports how many frames it dropped because the socket receive queue was full (as
``candump -d`` does). A link going down (``ip link set vcan0 down``) makes the next receive fail
with ENETDOWN: :class:`RigBus` reports ``bus_down``, waits for the link to come back and reports
``bus_up`` instead of failing the recording.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import socket
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import can
import can.cli
import can.util

from daq.canfilter import CanFilters, parse_filters
from daq.errors import BusError, ConfigError

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNEL = "vcan0"
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
DEFAULT_RCVBUF_BYTES = 8 * 1024 * 1024
_TIMESPEC = struct.Struct("@ll")
_U32 = struct.Struct("@I")
_IFF_UP = 0x1
_CAN_INV_FILTER = 0x20000000
_DOWN_ERRNOS = (errno.ENETDOWN, errno.ENODEV, errno.ENXIO)


@dataclass(frozen=True)
class BusConfig:
    """How to open a bus: python-can keyword arguments plus an optional config file."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    config_file: Path | None = None
    config_section: str = "default"
    extra: Mapping[str, Any] = field(default_factory=dict)
    filters: CanFilters = field(default_factory=CanFilters)

    def resolve(self) -> dict[str, Any]:
        """Merge python-can's configuration (without -i and --config) or the --config file
        (lowest), explicit options, and the rig defaults."""
        cfg: dict[str, Any] = {}
        if self.config_file is None and self.interface is None:
            cfg.update(python_can_config())
        if self.config_file is not None:
            if not self.config_file.is_file():
                raise ConfigError(f"{self.config_file}: python-can config file not found")
            try:
                cfg.update(can.util.load_file_config(self.config_file, self.config_section))
            except Exception as exc:
                raise ConfigError(f"{self.config_file}: cannot read python-can config: "
                                  f"{exc}") from exc
            if not cfg:
                raise ConfigError(f"{self.config_file}: no [{self.config_section}] section "
                                  "with bus settings")
        for key in ("interface", "channel", "bitrate", "data_bitrate"):
            value = getattr(self, key)
            if value is not None:
                cfg[key] = value
        if self.fd:
            cfg["fd"] = True
        cfg.update(self.extra)
        if "interface" not in cfg:
            cfg["interface"] = DEFAULT_INTERFACE
        if "channel" not in cfg:
            cfg["channel"] = DEFAULT_CHANNEL if cfg["interface"] == "socketcan" else "0"
        if "bitrate" in cfg:
            try:
                cfg["bitrate"] = int(cfg["bitrate"])
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"bitrate {cfg['bitrate']!r}: not an integer") from exc
        return cfg


#: where python-can looks, for the error messages
_PYTHON_CAN_SOURCES = "can.rc, CAN_INTERFACE/CAN_CHANNEL/CAN_BITRATE, ~/.canrc"


def python_can_config() -> dict[str, Any]:
    """The bus python-can's configuration names, as :func:`can.util.load_config` finds it
    (first source wins: ``can.rc``, environment, config files), without python-can's
    refusal of "no interface at all" (the rig default interface then applies)."""
    merged: dict[str, Any] = {}
    try:
        sources = [dict(can.rc), can.util.load_environment_config(),
                   can.util.load_file_config()]
    except Exception as exc:  # a malformed ~/.canrc or can.ini
        raise ConfigError(f"python-can configuration ({_PYTHON_CAN_SOURCES}): {exc}") from exc
    for src in sources:
        if "bustype" in src:  # python-can's legacy name
            src.setdefault("interface", src.pop("bustype"))
        for key, value in src.items():
            if key not in merged and value not in (None, ""):
                merged[key] = can.util.cast_from_string(value) if isinstance(value, str) \
                    else value
    if "interface" in merged and merged["interface"] not in can.VALID_INTERFACES:
        raise ConfigError(f"python-can configuration ({_PYTHON_CAN_SOURCES}): unknown "
                          f"interface {merged['interface']!r}")
    return merged


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's bus options (``-i -c -b --fd --data_bitrate --bus-kwargs``) + ``--config``."""
    can.cli.add_bus_arguments(parser, group_title="bus (as python-can's CLI)")
    parser.add_argument("--config", type=Path, metavar="FILE", default=None,
                        help="python-can config file ([default] section: interface, channel, "
                             "bitrate...); command-line options override it")
    parser.add_argument("--config-section", default="default", metavar="NAME",
                        help="section of --config to use (default: %(default)s)")


def bus_config_from_args(ns: argparse.Namespace) -> BusConfig:
    """Build a :class:`BusConfig` from options added by :func:`add_bus_arguments`."""
    extra = dict(getattr(ns, "bus_kwargs", {}) or {})
    if getattr(ns, "timing", None) is not None:
        extra["timing"] = ns.timing
    if getattr(ns, "can_filters", None):
        extra["can_filters"] = ns.can_filters
    return BusConfig(
        filters=parse_filters(getattr(ns, "can_filter", None)),
        interface=getattr(ns, "interface", None),
        channel=getattr(ns, "channel", None),
        bitrate=getattr(ns, "bitrate", None),
        fd=bool(getattr(ns, "fd", False)),
        data_bitrate=getattr(ns, "data_bitrate", None),
        config_file=getattr(ns, "config", None),
        config_section=getattr(ns, "config_section", "default"),
        extra=extra,
    )


class RxMessage(can.Message):
    """A received frame that also carries the kernel's receive time exactly, in integer ns
    (``timestamp`` as a float loses the last ~100 ns at today's epoch)."""

    __slots__ = ("t_ns",)

    t_ns: int


@dataclass(frozen=True)
class BusEvent:
    """Bus health change for the ``/events`` channel."""

    t_ns: int
    kind: str  # bus_down | bus_up | rx_overflow | bus_error
    source: str
    detail: str
    data: dict[str, Any] = field(default_factory=dict)


def _link_up(channel: str) -> bool | None:
    """IFF_UP of a network interface from sysfs; None when it does not exist."""
    try:
        flags = Path(f"/sys/class/net/{channel}/flags").read_text()
    except OSError:
        return None
    return bool(int(flags, 16) & _IFF_UP)


class RigBus:
    """A python-can bus with rx-overflow counting and bus down/up survival (context manager).

    ``recv`` returns a :class:`can.Message` or ``None`` on timeout and never raises for a link
    that went down; :meth:`poll_events` hands out what happened to the bus since the last call.
    ``rx_overflows`` is the kernel's total of dropped frames, ``None`` where not available.
    """

    def __init__(self, config: BusConfig | None = None, *,
                 rcvbuf_bytes: int | None = DEFAULT_RCVBUF_BYTES, **kwargs: Any) -> None:
        self.config = config or BusConfig(extra=kwargs)
        self.rcvbuf_bytes = rcvbuf_bytes
        #: socket receive buffer the kernel granted (socketcan only)
        self.rcvbuf_granted: int | None = None
        self._kwargs = self.config.resolve()
        self.interface = str(self._kwargs["interface"])
        self.channel = str(self._kwargs["channel"])
        self.channel_info = f"{self.interface}:{self.channel}"
        self._events: list[BusEvent] = []
        self._down = False
        self._next_check = 0.0
        self.rx_overflows: int | None = None
        self._ovfl_reported = 0
        self._sock: socket.socket | None = None
        self._bus: can.BusABC | None = None
        self._sw_filter: CanFilters | None = None
        self._bus = self._open()
        self._closed = False

    # ----------------------------------------------------------------- open/close
    def _open(self) -> can.BusABC:
        try:
            bus = can.Bus(**self._kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise BusError(f"cannot open bus {self.channel_info}: {exc}") from exc
        self._apply_filters(bus)
        self._sock = None
        sock = getattr(bus, "socket", None)
        if self.interface == "socketcan" and isinstance(sock, socket.socket):
            if self.rcvbuf_bytes:
                self._grow_rcvbuf(sock, self.rcvbuf_bytes)
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
                self._sock = sock
                if self.rx_overflows is None:
                    self.rx_overflows = 0
            except OSError:
                self._sock = None  # kernel without SO_RXQ_OVFL: python-can's path
        return bus

    def _apply_filters(self, bus: can.BusABC) -> None:
        flt = self.config.filters
        if not flt:
            return
        if self.interface == "socketcan":  # the kernel knows inverse filters (CAN_INV_FILTER)
            bus.set_filters([{"can_id": f.can_id | (_CAN_INV_FILTER if f.inverse else 0),
                              "can_mask": f.can_mask} for f in flt.filters])
        elif (as_python_can := flt.python_can()) is not None:
            bus.set_filters(as_python_can)
        else:
            self._sw_filter = flt  # applied by recv()

    def _grow_rcvbuf(self, sock: socket.socket, size: int) -> None:
        """A large receive queue rides out scheduling hiccups (as ``candump -r``): the default
        ~200 kB holds only a few hundred CAN frames. SO_RCVBUFFORCE needs CAP_NET_ADMIN;
        otherwise SO_RCVBUF, capped by net.core.rmem_max."""
        for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, size)
                break
            except OSError:
                continue
        with contextlib.suppress(OSError):
            self.rcvbuf_granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    def __enter__(self) -> RigBus:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if getattr(self, "_closed", True):
            return
        self._closed = True
        if self._bus is not None:
            with contextlib.suppress(can.CanError, OSError):
                self._bus.shutdown()
            self._bus = None

    @property
    def bus(self) -> can.BusABC:
        if self._bus is None:
            raise BusError(f"bus {self.channel_info} is closed")
        return self._bus

    @property
    def rx_overflow_available(self) -> bool:
        return self._sock is not None

    # ----------------------------------------------------------------- I/O
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send a frame; a link that went down and is up again does not fail the send.

        After ``ip link set ... down`` the kernel leaves ENETDOWN pending on every socket and
        reports it on the next operation, even if the link is back up by then: retry once.
        """
        for attempt in (0, 1):
            try:
                self.bus.send(msg, timeout)
                return
            except can.CanOperationError as exc:
                stale = (exc.error_code in _DOWN_ERRNOS and attempt == 0
                         and self.interface == "socketcan" and _link_up(self.channel))
                if not stale:
                    raise BusError(f"send on {self.channel_info} failed: {exc}") from exc
            except can.CanError as exc:
                raise BusError(f"send on {self.channel_info} failed: {exc}") from exc

    def poll_events(self) -> list[BusEvent]:
        out, self._events = self._events, []
        return out

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._closed:
            raise BusError(f"bus {self.channel_info} is closed")
        if self._down:
            return self._wait_up(timeout)
        try:
            if self._sock is not None:
                return self._recv_socketcan(self._sock, timeout)
            msg = self.bus.recv(timeout)
            if msg is not None and self._sw_filter is not None and \
                    not self._sw_filter.matches(msg.arbitration_id):
                return None  # filtered out: the caller sees an idle poll
            return msg
        except can.CanOperationError as exc:
            if exc.error_code in _DOWN_ERRNOS:
                self._went_down(str(exc), exc.error_code)
                return None
            raise BusError(f"receive on {self.channel_info} failed: {exc}") from exc
        except OSError as exc:
            if exc.errno in _DOWN_ERRNOS:
                self._went_down(exc.strerror or str(exc), exc.errno)
                return None
            raise BusError(f"receive on {self.channel_info} failed: {exc}") from exc
        except can.CanError as exc:
            raise BusError(f"receive on {self.channel_info} failed: {exc}") from exc

    def _went_down(self, why: str, code: int | None) -> None:
        self._down = True
        self._down_code = code
        self._events.append(BusEvent(time.time_ns(), "bus_down", self.channel_info,
                                     f"{self.channel_info} went down: {why}",
                                     {"errno": code}))

    def _wait_up(self, timeout: float | None) -> can.Message | None:
        """While down: poll the link state; reopen the socket if the device was recreated."""
        now = time.monotonic()
        if now < self._next_check:
            time.sleep(min(timeout or 0.0, self._next_check - now))
            return None
        self._next_check = now + 0.1
        state = _link_up(self.channel) if self.interface == "socketcan" else True
        if not state:
            time.sleep(min(timeout or 0.0, 0.1))
            return None
        if self._down_code in (errno.ENODEV, errno.ENXIO):
            # the device was deleted and recreated: the old socket is unbound
            if self._bus is not None:
                with contextlib.suppress(can.CanError, OSError):
                    self._bus.shutdown()
            try:
                self._bus = self._open()
            except BusError:
                return None
        self._down = False
        self._events.append(BusEvent(time.time_ns(), "bus_up", self.channel_info,
                                     f"{self.channel_info} is up again", {}))
        return None

    def _recv_socketcan(self, sock: socket.socket, timeout: float | None) -> can.Message | None:
        """python-can's socketcan receive plus the SO_RXQ_OVFL drop counter."""
        import select

        from can.interfaces.socketcan import constants
        from can.interfaces.socketcan.socketcan import dissect_can_frame

        if timeout != 0.0:
            ready, _, _ = select.select([sock], [], [], timeout)
            if not ready:
                return None
        try:
            cf, anc, flags, addr = sock.recvmsg(
                constants.CANFD_MTU, socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(4),
                socket.MSG_DONTWAIT,
            )
        except BlockingIOError:
            return None
        ts_ns: int | None = None
        for level, ctype, cdata in anc:
            if level != socket.SOL_SOCKET:
                continue
            if ctype == SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack_from(cdata)
                ts_ns = sec * 1_000_000_000 + nsec
            elif ctype == SO_RXQ_OVFL:
                total = _U32.unpack_from(cdata)[0]
                self.rx_overflows = total
                if total > self._ovfl_reported:
                    self._events.append(BusEvent(
                        time.time_ns(), "rx_overflow", self.channel_info,
                        f"kernel dropped {total - self._ovfl_reported} frame(s): socket receive "
                        "queue full", {"dropped": total - self._ovfl_reported, "total": total}))
                    self._ovfl_reported = total
        can_id, dlc, fd_flags, data = dissect_can_frame(cf)
        ext = bool(can_id & constants.CAN_EFF_FLAG)
        if ts_ns is None:
            ts_ns = time.time_ns()
        msg = RxMessage(
            timestamp=ts_ns / 1e9,
            channel=addr[0] if isinstance(addr, tuple) else self.channel,
            arbitration_id=can_id & (0x1FFFFFFF if ext else 0x7FF),
            is_extended_id=ext,
            is_remote_frame=bool(can_id & constants.CAN_RTR_FLAG),
            is_error_frame=bool(can_id & constants.CAN_ERR_FLAG),
            is_fd=len(cf) == constants.CANFD_MTU,
            bitrate_switch=bool(fd_flags & constants.CANFD_BRS),
            error_state_indicator=bool(fd_flags & constants.CANFD_ESI),
            is_rx=not bool(flags & socket.MSG_DONTROUTE),
            dlc=dlc,
            data=data,
        )
        msg.t_ns = ts_ns
        return msg


def open_bus(config: BusConfig | None = None, **kwargs: Any) -> RigBus:
    """Open a bus (``open_bus(interface="virtual", channel="t1")`` or from a config)."""
    return RigBus(config, **kwargs)


def platform_has_socketcan() -> bool:
    return hasattr(socket, "AF_CAN") and os.path.isdir("/proc/net/can")
