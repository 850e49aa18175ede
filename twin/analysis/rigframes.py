"""The shipped rig's frames re-spoken in another rig's DBC: :class:`RigTranslator`.

The emulator (and so ``rigtwin emulate``/``demo``) sends frames of the shipped DBC. With a rig
file, :class:`TranslatingBus` puts each frame on the bus as the rig's DBC would carry the same
measurements: the shipped frame is decoded, every rig signal mapped from one of its signals
gets ``value / factor`` (the rig file's ``canonical = factor * value`` inverted), and each rig
message is sent when the shipped message feeding its first mapped signal arrives (other
signals hold their last value). A rig signal named ``counter`` counts its frames mod 256; any
other unmapped signal is sent as 0. Frames the shipped DBC cannot decode (the emulator's
unknown-id and bad-length faults) pass through untouched; shipped messages the rig does not
map (a status message the rig lacks) are not sent.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import can

from daq.codec import load_dbc
from daq.schema import DEFAULT_DBC
from twin.analysis.rigfile import MEASUREMENTS, RigDescription

COUNTER_SIGNAL = "counter"


@dataclass(frozen=True)
class _Target:
    """One rig message and where each of its signals comes from."""

    message: Any  # cantools Message of the rig's DBC
    sources: dict[str, tuple[str, str, float]]  # rig signal -> (shipped msg, signal, factor)


class RigTranslator:
    """Shipped-DBC frames -> frames of ``rig``'s DBC (see module doc)."""

    def __init__(self, rig: RigDescription) -> None:
        self.rig = rig
        self._src = load_dbc(DEFAULT_DBC)
        dst = load_dbc(rig.dbc_path)
        by_msg: dict[str, dict[str, tuple[str, str, float]]] = {}
        driver: dict[str, str] = {}
        for key, ref in rig.signals.items():
            meas = MEASUREMENTS[key]
            by_msg.setdefault(ref.message, {})[ref.signal] = (meas.message, meas.signal,
                                                              ref.factor)
            driver.setdefault(ref.message, meas.message)
        self._targets: dict[str, list[_Target]] = {}
        for name, sources in by_msg.items():
            self._targets.setdefault(driver[name], []).append(
                _Target(dst.get_message_by_name(name), sources))
        self._latest: dict[str, dict[str, Any]] = {}
        self._counts: dict[str, int] = {}

    def translate(self, msg: can.Message) -> list[can.Message]:
        """The frames the rig would send for ``msg`` (none, one or several)."""
        try:
            src = self._src.get_message_by_frame_id(msg.arbitration_id)
            values = src.decode(bytes(msg.data), decode_choices=False)
        except Exception:  # unknown id or bad length: a fault frame, kept as it is
            return [msg]
        self._latest[src.name] = dict(values)  # type: ignore[arg-type]  # a plain decode
        out: list[can.Message] = []
        for target in self._targets.get(src.name, ()):
            m = target.message
            data: dict[str, float] = {}
            for sig in m.signals:
                if sig.name in target.sources:
                    smsg, ssig, factor = target.sources[sig.name]
                    data[sig.name] = float(self._latest.get(smsg, {}).get(ssig, 0.0)) / factor
                elif sig.name == COUNTER_SIGNAL:
                    n = self._counts.get(m.name, 0)
                    self._counts[m.name] = n + 1
                    data[sig.name] = n % 256
                else:
                    data[sig.name] = 0
            out.append(can.Message(
                timestamp=msg.timestamp, arbitration_id=m.frame_id,
                is_extended_id=bool(m.is_extended_frame),
                data=m.encode(data, scaling=True, strict=False), channel=msg.channel))
        return out


class TranslatingBus:
    """A bus whose ``send`` speaks the rig's DBC (:class:`RigTranslator`); everything else is
    the wrapped bus's. It does not own the bus: closing it is the caller's."""

    def __init__(self, bus: can.BusABC, rig: RigDescription) -> None:
        self._bus = bus
        self.translator = RigTranslator(rig)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        for m in self.translator.translate(msg):
            self._bus.send(m, timeout)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)
