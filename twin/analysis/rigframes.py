"""Frames and samples between the shipped layout and a rig's DBC, one at a time.

:class:`SampleMapper` turns a rig's decoded samples into the canonical layout as they arrive
(``rigtwin live --rig``); :class:`RigTranslator` does the reverse for frames, so the emulator
can speak a rig's DBC.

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

from daq.codec import DecodedSample, load_dbc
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


class SampleMapper:
    """Decoded samples of a rig's DBC -> samples in the canonical layout, one at a time (the
    streaming form of :meth:`RigDescription.canonical_blocks`, for the live twin).

    A canonical message is emitted with each sample of the message feeding its first mapped
    measurement; measurements from other messages hold their latest value (at most one of
    their sample periods old). Samples of messages the rig does not map pass through; the
    shipped rig maps everything onto itself, so its samples pass through unchanged.
    """

    def __init__(self, rig: RigDescription) -> None:
        self.canonical = rig.is_canonical
        self._latest: dict[str, dict[str, float]] = {}
        #: source message -> canonical messages it drives
        self._drives: dict[str, list[str]] = {}
        #: canonical message -> [(canonical signal, source message, source signal, factor)]
        self._fields: dict[str, list[tuple[str, str, str, float]]] = {}
        self._used: set[str] = set()
        for key, ref in rig.signals.items():
            meas = MEASUREMENTS[key]
            fields = self._fields.setdefault(meas.message, [])
            if not fields:
                self._drives.setdefault(ref.message, []).append(meas.message)
            fields.append((meas.signal, ref.message, ref.signal, ref.factor))
            self._used.add(ref.message)

    def map(self, sample: DecodedSample) -> list[DecodedSample]:
        """The canonical samples ``sample`` completes (often one; none for a secondary)."""
        if self.canonical or sample.message not in self._used:
            return [sample]
        self._latest[sample.message] = sample.values
        out: list[DecodedSample] = []
        for canonical in self._drives.get(sample.message, ()):
            values: dict[str, float] = {}
            for sig, msg, src_sig, factor in self._fields[canonical]:
                v = self._latest.get(msg, {}).get(src_sig)
                if v is not None:
                    values[sig] = float(v) * factor
            out.append(DecodedSample(canonical, sample.t_ns, sample.rx_t_ns, sample.counter,
                                     values))
        return out
