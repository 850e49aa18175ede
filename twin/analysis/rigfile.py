"""Rig description file: which DBC message/signal is which measurement, and how gauges read.

A rig file (TOML) names its DBC and maps each *measurement* of the analysis onto a
``MESSAGE.signal`` of that DBC, with a unit factor; :meth:`RigDescription.canonical_blocks`
turns the decoded blocks of a recording into the layout the analysis reads (the shipped DBC's
``STRAIN``/``ACCEL``/``RIG_STATUS`` names, :data:`MEASUREMENTS`), so the rest of the analysis is
the same for every rig. The shipped rig file (:data:`SHIPPED_RIG_PATH`) maps the shipped DBC onto
itself: with it the blocks are passed through untouched.

Format (every key but ``dbc`` and the three strains optional)::

    name = "my rig"
    dbc = "amps.dbc"            # relative to the rig file; "shipped" = the shipped dbc/rig.dbc

    [signals]                   # measurement = "MESSAGE.signal" or a table
    axle_left = "GAUGES.ch1"
    axle_right = { signal = "GAUGES.ch2", factor = 0.001, unit = "uV" }  # factor * value
    ...

    [gauges.axle_left]          # a calibration known independently of the model
    gain_mv_per_rad = 1185.0
    offset_mv = 0.0             # optional: absent -> the rest level of the recording
    source = "shunt"            # shunt | dead-weight

    [sample_rate_hz]            # nominal node rate of messages that carry no counter
    GAUGES = 2000.0

Gains and offsets apply to the canonical value (mV for strains): a gauge read in another unit
(µε, V) gets its ``factor`` to mV-equivalent, so one gain table serves every rig.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools
import numpy as np
from numpy.typing import NDArray

from daq.codec import load_dbc
from daq.errors import DbcError
from daq.schema import DEFAULT_DBC
from twin.analysis.testrun import TWIST_CHANNELS
from twin.errors import ParameterError
from twin.model.paramfile import read_toml

FloatArray = NDArray[np.float64]

SHIPPED_RIG_PATH = Path(__file__).resolve().parent / "rigs" / "shipped.toml"
STRAIN_MESSAGE = "STRAIN"
ACCEL_MESSAGE = "ACCEL"
STATUS_MESSAGE = "RIG_STATUS"


@dataclass(frozen=True)
class Measurement:
    """One measurement of the analysis: where it lands in the canonical layout."""

    name: str
    message: str
    signal: str
    unit: str
    required: bool = False
    #: a level held between samples (status flags, masses): resampled by hold, not interpolated
    held: bool = False


#: every measurement the analysis knows, by rig-file key
MEASUREMENTS: dict[str, Measurement] = {m.name: m for m in (
    Measurement("axle_left", STRAIN_MESSAGE, "axle_left_mV", "mV", required=True),
    Measurement("axle_right", STRAIN_MESSAGE, "axle_right_mV", "mV", required=True),
    Measurement("output_shaft", STRAIN_MESSAGE, "output_shaft_mV", "mV", required=True),
    Measurement("bar_left", ACCEL_MESSAGE, "bar_left_m_per_s2", "m/s^2"),
    Measurement("bar_right", ACCEL_MESSAGE, "bar_right_m_per_s2", "m/s^2"),
    Measurement("pinion", ACCEL_MESSAGE, "pinion_tangential_m_per_s2", "m/s^2"),
    Measurement("magnet_left", STATUS_MESSAGE, "magnet_left", "", held=True),
    Measurement("magnet_right", STATUS_MESSAGE, "magnet_right", "", held=True),
    Measurement("test_state", STATUS_MESSAGE, "test_state", "", held=True),
    Measurement("mass_left", STATUS_MESSAGE, "mass_left_kg", "kg", held=True),
    Measurement("mass_right", STATUS_MESSAGE, "mass_right_kg", "kg", held=True),
    Measurement("arm", STATUS_MESSAGE, "arm_length_m", "m", held=True),
    Measurement("test_id", STATUS_MESSAGE, "test_id", "", held=True),
)}
CALIBRATION_SOURCES = ("shunt", "dead-weight")


@dataclass(frozen=True)
class SignalRef:
    """A DBC signal feeding a measurement: ``canonical = factor * decoded value``."""

    message: str
    signal: str
    factor: float = 1.0
    unit: str = ""


@dataclass(frozen=True)
class GaugeCalibration:
    """A gauge calibration known independently of the model (shunt or dead-weight)."""

    channel: str
    gain_mv_per_rad: float
    offset_mv: float | None  # None: taken from the recording's rest level
    source: str


@dataclass(frozen=True)
class RigDescription:
    """A parsed rig file (see module doc)."""

    name: str
    origin: str  # the file, for messages
    dbc_path: Path
    signals: dict[str, SignalRef]
    gauges: dict[str, GaugeCalibration] = field(default_factory=dict)
    sample_rates_hz: dict[str, float] = field(default_factory=dict)

    @property
    def is_canonical(self) -> bool:
        """True when every measurement is already where the analysis reads it (factor 1)."""
        return all(ref.message == MEASUREMENTS[k].message and ref.signal == MEASUREMENTS[k].signal
                   and ref.factor == 1.0 for k, ref in self.signals.items())

    def messages(self, canonical: str) -> list[str]:
        """The DBC messages feeding one canonical message (e.g. all status sources)."""
        out: list[str] = []
        for k, ref in self.signals.items():
            if MEASUREMENTS[k].message == canonical and ref.message not in out:
                out.append(ref.message)
        return out

    def has(self, measurement: str) -> bool:
        return measurement in self.signals

    def canonical_blocks(self, blocks: Mapping[str, Any]) -> dict[str, Any]:
        """Decoded blocks (message -> :class:`twin.analysis.measured.SignalBlock`) into the
        canonical layout: one block per canonical message, on the times of the message of its
        first mapped measurement (others interpolated, levels held). Blocks of messages no
        measurement reads are kept under their own name unless it clashes with a canonical one.
        """
        if self.is_canonical:
            return dict(blocks)
        out: dict[str, Any] = {}
        for canonical in (STRAIN_MESSAGE, ACCEL_MESSAGE, STATUS_MESSAGE):
            refs = [(MEASUREMENTS[k], ref) for k, ref in self.signals.items()
                    if MEASUREMENTS[k].message == canonical and ref.message in blocks]
            if not refs:
                continue
            base = blocks[refs[0][1].message]
            t = base.t_ns
            values: dict[str, FloatArray] = {}
            for meas, ref in refs:
                src = blocks[ref.message]
                if ref.signal not in src.values:
                    continue
                v = np.asarray(src.values[ref.signal], dtype=np.float64) * ref.factor
                if ref.message != base.message:
                    v = _resample(src.t_ns, v, t, meas.held)
                values[meas.signal] = v
            out[canonical] = type(base)(canonical, t, values)  # a measured.SignalBlock
        used = {ref.message for ref in self.signals.values()}
        for name, b in blocks.items():
            if name not in used and name not in out:
                out[name] = b
        return out

    def trigger_fields(self) -> dict[str, Any]:
        """:class:`daq.trigger.TriggerConfig` fields naming this rig's magnet and bar-accel
        signals (each pair only when the rig maps it in one message), and ``accel_scale``:
        m/s^2 per unit of the recorded bar-accel signal (divide the threshold by it)."""
        out: dict[str, Any] = {"accel_scale": 1.0}
        for keys, msg_field, sig_field in ((("magnet_left", "magnet_right"), "status_message",
                                             "magnet_signals"),
                                            (("bar_left", "bar_right"), "accel_message",
                                             "accel_signals")):
            refs = [self.signals[k] for k in keys if k in self.signals]
            if refs and len({r.message for r in refs}) == 1:
                out[msg_field] = refs[0].message
                out[sig_field] = tuple(r.signal for r in refs)
                if msg_field == "accel_message":
                    out["accel_scale"] = refs[0].factor
        return out

    def describe(self) -> dict[str, Any]:
        """JSON-ready: the file, the DBC and the mapping."""
        return {
            "name": self.name, "file": self.origin, "dbc": str(self.dbc_path),
            "signals": {k: {"message": r.message, "signal": r.signal, "factor": r.factor,
                            "unit": r.unit} for k, r in self.signals.items()},
            "gauges": {k: {"gain_mv_per_rad": g.gain_mv_per_rad, "offset_mv": g.offset_mv,
                           "source": g.source} for k, g in self.gauges.items()},
            "sample_rate_hz": dict(self.sample_rates_hz),
        }


def _resample(t_src: NDArray[np.int64], v: FloatArray, t: NDArray[np.int64],
              held: bool) -> FloatArray:
    if t_src.size == 0:
        return np.full(t.size, np.nan)
    if held:  # the last value at or before each time (NaN before the first)
        k = np.searchsorted(t_src, t, side="right") - 1
        out = v[np.clip(k, 0, None)].copy()
        out[k < 0] = np.nan
        return np.asarray(out, dtype=np.float64)
    return np.asarray(np.interp(t.astype(np.float64), t_src.astype(np.float64), v,
                                left=np.nan, right=np.nan), dtype=np.float64)


# -- reading ----------------------------------------------------------------------------------


def _finite(d: Mapping[str, Any], name: str, origin: str, key: str) -> float:
    v = d[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ParameterError(f"{origin}: {key}.{name}: expected a finite number, got {v!r}")
    return float(v)


def _signal_ref(key: str, spec: Any, origin: str, db: Any, dbc: Path) -> SignalRef:
    where = f"{origin}: signals.{key}"
    if isinstance(spec, str):
        spec = {"signal": spec}
    if not isinstance(spec, Mapping) or not isinstance(spec.get("signal"), str):
        raise ParameterError(f"{where}: expected \"MESSAGE.signal\" or a table with "
                             "signal = \"MESSAGE.signal\"")
    unknown = set(spec) - {"signal", "factor", "unit"}
    if unknown:
        raise ParameterError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} "
                             "(known: signal, factor, unit)")
    message, dot, signal = spec["signal"].partition(".")
    if not dot or not message or not signal:
        raise ParameterError(f"{where}: {spec['signal']!r} is not MESSAGE.signal")
    try:
        msg = db.get_message_by_name(message)
    except KeyError:
        raise ParameterError(f"{where}: message {message!r} is not in {dbc} (has: "
                             f"{', '.join(sorted(m.name for m in db.messages))})") from None
    names = [s.name for s in msg.signals]
    if signal not in names:
        raise ParameterError(f"{where}: message {message} of {dbc} has no signal {signal!r} "
                             f"(has: {', '.join(names)})")
    factor = _finite(spec, "factor", origin, f"signals.{key}") if "factor" in spec else 1.0
    if factor == 0.0:
        raise ParameterError(f"{where}.factor: must not be zero")
    unit = spec.get("unit", msg.get_signal_by_name(signal).unit or "")
    return SignalRef(message, signal, factor, str(unit))


def _gauge(ch: str, g: Any, origin: str) -> GaugeCalibration:
    key = f"gauges.{ch}"
    if ch not in TWIST_CHANNELS:
        raise ParameterError(f"{origin}: {key}: unknown gauge (known: {', '.join(TWIST_CHANNELS)})")
    if not isinstance(g, Mapping):
        raise ParameterError(f"{origin}: {key}: expected a table")
    if "gain_mv_per_rad" not in g:
        raise ParameterError(f"{origin}: {key}.gain_mv_per_rad: missing")
    gain = _finite(g, "gain_mv_per_rad", origin, key)
    if gain == 0.0:
        raise ParameterError(f"{origin}: {key}.gain_mv_per_rad: must not be zero")
    offset = _finite(g, "offset_mv", origin, key) if "offset_mv" in g else None
    source = g.get("source")
    if source not in CALIBRATION_SOURCES:
        raise ParameterError(f"{origin}: {key}.source: expected one of "
                             f"{', '.join(CALIBRATION_SOURCES)}, got {source!r} (without a "
                             "known calibration leave the gauge out: the load step is used)")
    return GaugeCalibration(ch, gain, offset, str(source))


def rig_from_dict(d: Mapping[str, Any], origin: str, base_dir: Path) -> RigDescription:
    """A :class:`RigDescription` from the parsed TOML; errors name ``origin`` and the key."""
    known = {"name", "dbc", "signals", "gauges", "sample_rate_hz"}
    unknown = set(d) - known
    if unknown:
        raise ParameterError(f"{origin}: unknown key(s) {', '.join(sorted(unknown))} "
                             f"(known: {', '.join(sorted(known))})")
    dbc_text = d.get("dbc")
    if not isinstance(dbc_text, str) or not dbc_text:
        raise ParameterError(f"{origin}: dbc: missing (path of the DBC, relative to the rig "
                             "file, or \"shipped\")")
    dbc = DEFAULT_DBC if dbc_text == "shipped" else (base_dir / dbc_text)
    try:
        db = cached_dbc(dbc)
    except DbcError as exc:
        raise ParameterError(f"{origin}: dbc: {exc}") from exc
    sigs = d.get("signals")
    if not isinstance(sigs, Mapping):
        raise ParameterError(f"{origin}: signals: missing table (measurement = "
                             "\"MESSAGE.signal\")")
    signals: dict[str, SignalRef] = {}
    for key, spec in sigs.items():
        if key not in MEASUREMENTS:
            raise ParameterError(f"{origin}: signals.{key}: unknown measurement (known: "
                                 f"{', '.join(MEASUREMENTS)})")
        signals[key] = _signal_ref(key, spec, origin, db, dbc)
    missing = [k for k, m in MEASUREMENTS.items() if m.required and k not in signals]
    if missing:
        raise ParameterError(f"{origin}: signals: missing {', '.join(missing)} (the strains "
                             "are required)")
    gauges_d = d.get("gauges", {})
    if not isinstance(gauges_d, Mapping):
        raise ParameterError(f"{origin}: gauges: expected a table")
    gauges = {ch: _gauge(ch, g, origin) for ch, g in gauges_d.items()}
    rates_d = d.get("sample_rate_hz", {})
    if not isinstance(rates_d, Mapping):
        raise ParameterError(f"{origin}: sample_rate_hz: expected a table (MESSAGE = Hz)")
    names = {m.name for m in db.messages}
    rates: dict[str, float] = {}
    for msg in rates_d:
        if msg not in names:
            raise ParameterError(f"{origin}: sample_rate_hz.{msg}: no such message in {dbc}")
        rate = _finite(rates_d, msg, origin, "sample_rate_hz")
        if not 0 < rate <= 1e6:
            raise ParameterError(f"{origin}: sample_rate_hz.{msg}: must be in (0, 1e6] Hz")
        rates[msg] = rate
    return RigDescription(str(d.get("name", origin)), origin, dbc, signals, gauges, rates)


def load_rig(path: str | Path) -> RigDescription:
    """Read and validate a rig file; errors name the file and the key."""
    p = Path(path)
    return rig_from_dict(read_toml(p, "rig file"), str(p), p.parent)


def shipped_rig() -> RigDescription:
    """The shipped rig (``dbc/rig.dbc`` as the analysis reads it); read once per process while
    the file is unchanged (a series of replays asks for it per test)."""
    key = _stamp(SHIPPED_RIG_PATH)
    rig = _SHIPPED.get(key)
    if rig is None:
        _SHIPPED.clear()
        rig = _SHIPPED[key] = load_rig(SHIPPED_RIG_PATH)
    return rig


def cached_dbc(path: str | Path) -> cantools.database.can.Database:
    """:func:`daq.codec.load_dbc`, parsed once per process per unchanged file (path, size
    and modification time); the databases are read, never changed, by the analysis."""
    p = Path(path)
    try:
        key = (str(p.resolve()), *_stamp(p))
    except OSError:  # missing or unreadable: load_dbc says so
        return load_dbc(p)
    db = _DBCS.get(key)
    if db is None:
        if len(_DBCS) >= 16:
            _DBCS.clear()
        db = _DBCS[key] = load_dbc(p)
    return db


def _stamp(p: Path) -> tuple[int, int]:
    st = p.stat()
    return st.st_mtime_ns, st.st_size


_SHIPPED: dict[tuple[int, int], RigDescription] = {}
_DBCS: dict[tuple[str, int, int], cantools.database.can.Database] = {}
