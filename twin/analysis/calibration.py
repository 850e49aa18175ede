"""Sensor map: how each measured channel relates to a model coordinate or channel.

Strain gauges. A bridge reads ``mv = offset_mv + gain_mv_per_rad * twist_rad`` where ``twist_rad``
is the model channel ``"twist_" + channel`` (positive under the mass load). The map holds one
:class:`ChannelCalibration` per twist channel (:data:`twin.analysis.testrun.TWIST_CHANNELS`).

* :func:`nominal_sensor_map` -- datasheet gains from ``twin/model/params/sensors.toml`` (zero
  offsets), for live use before any load step and for tests without one;
* :func:`calibrate_from_load_step` -- the default for mass-release tests: the model predicts the
  static twist before the release (full load) and after it (mean load only); the measured levels
  before and after give, per gauge, ``gain = (pre - post) / (twist_before - twist_after)`` and
  ``offset = pre - gain * twist_before``;
* :func:`calibrate_at_rest` -- no load step (rocking): nominal gains, offset from the rest level
  at the end of the recording, where the model sits at its static twist under the mean load.

Windows (seconds from the release): the pre-release level is the mean over
``[-PRE_WINDOW_S, -PRE_GAP_S]``; the post-release level the mean over the last whole number of
model first-mode periods (at most :data:`POST_MAX_S`) that end at the last sample, so the decaying
shuffle oscillation averages out. Both windows are stored in :attr:`SensorMap.info`.

Accelerometers. ``accel = sign * radius_m * angular acceleration of dof``: the bar-end
accelerometers measure the hub's angular acceleration at the load arm (``radius_is_arm``: the
arm of the test replaces ``radius_m``), the pinion-nose accelerometer the final-drive pinion's at
its mounting radius. A mapping applies only where the model has that coordinate.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.analysis.measured import STRAIN_MESSAGE, MeasuredTest
from twin.analysis.rigfile import GaugeCalibration
from twin.analysis.testrun import STRAIN_SIGNALS, TWIST_CHANNELS
from twin.errors import ExperimentError, ParameterError
from twin.experiments.registry import ExperimentSetup, first_mode_hz, static_equilibrium
from twin.model.paramfile import read_text, read_toml
from twin.model.system import System

FloatArray = NDArray[np.float64]

NOMINAL_PATH = Path(__file__).resolve().parents[1] / "model" / "params" / "sensors.toml"
PRE_WINDOW_S = 0.5
PRE_GAP_S = 0.005
POST_MAX_S = 1.5
POST_MIN_START_S = 0.5


@dataclass(frozen=True)
class ChannelCalibration:
    """Bridge of one twist channel: ``mv = offset_mv + gain_mv_per_rad * twist_rad``."""

    channel: str
    signal: str
    offset_mv: float
    gain_mv_per_rad: float
    source: str

    def to_rad(self, mv: FloatArray) -> FloatArray:
        """Twist (rad) from bridge output (mV), shape (n,) -> (n,)."""
        return np.asarray((np.asarray(mv, dtype=float) - self.offset_mv) / self.gain_mv_per_rad,
                          dtype=np.float64)

    def to_mv(self, rad: FloatArray) -> FloatArray:
        """Bridge output (mV) of a twist (rad), shape (n,) -> (n,)."""
        return np.asarray(self.offset_mv + self.gain_mv_per_rad * np.asarray(rad, dtype=float),
                          dtype=np.float64)


@dataclass(frozen=True)
class AccelCalibration:
    """Accelerometer: ``accel = sign * radius_m * angular acceleration of dof``."""

    signal: str
    dof: str
    radius_m: float
    sign: float = 1.0
    radius_is_arm: bool = False


@dataclass(frozen=True)
class SensorMap:
    """Calibration of every measured channel (see module doc)."""

    channels: dict[str, ChannelCalibration]
    accel: dict[str, AccelCalibration] = field(default_factory=dict)
    source: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def calibration(self, channel: str) -> ChannelCalibration:
        try:
            return self.channels[channel]
        except KeyError:
            raise ParameterError(f"sensor map ({self.source}): no channel {channel!r} "
                                 f"(has: {', '.join(self.channels)})") from None

    def to_rad(self, channel: str, mv: FloatArray) -> FloatArray:
        """Twist (rad) of ``channel`` from its bridge output (mV), shape (n,) -> (n,)."""
        return self.calibration(channel).to_rad(mv)

    def to_mv(self, channel: str, rad: FloatArray) -> FloatArray:
        """Bridge output (mV) of ``channel`` for a twist (rad), shape (n,) -> (n,)."""
        return self.calibration(channel).to_mv(rad)

    def with_arm(self, arm_length_m: float) -> SensorMap:
        """The map with the bar accelerometers' radius set to the test's load arm."""
        if not math.isfinite(arm_length_m) or arm_length_m <= 0:
            return self
        acc = {k: replace(a, radius_m=arm_length_m) if a.radius_is_arm else a
               for k, a in self.accel.items()}
        return replace(self, accel=acc)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``{"source", "channels": {ch: {...}}, "accel": {signal: {...}}, "info"}``."""
        return {
            "source": self.source,
            "channels": {
                ch: {"signal": c.signal, "offset_mv": c.offset_mv,
                     "gain_mv_per_rad": c.gain_mv_per_rad, "source": c.source}
                for ch, c in self.channels.items()
            },
            "accel": {
                sig: {"dof": a.dof, "radius_m": a.radius_m, "sign": a.sign,
                      "radius_is_arm": a.radius_is_arm}
                for sig, a in self.accel.items()
            },
            "info": _jsonable(self.info),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], origin: str = "sensor map") -> SensorMap:
        """Inverse of :meth:`to_dict`; errors name ``origin`` and the key."""
        if not isinstance(d, Mapping):
            raise ParameterError(f"{origin}: expected a table at the top level")
        source = str(d.get("source", origin))
        chans = d.get("channels")
        if not isinstance(chans, Mapping) or not chans:
            raise ParameterError(f"{origin}: missing table 'channels'")
        channels: dict[str, ChannelCalibration] = {}
        for ch, c in chans.items():
            key = f"channels.{ch}"
            if ch not in TWIST_CHANNELS:
                raise ParameterError(f"{origin}: {key}: unknown channel (known: "
                                     f"{', '.join(TWIST_CHANNELS)})")
            if not isinstance(c, Mapping):
                raise ParameterError(f"{origin}: {key}: expected a table")
            gain = _number(c, "gain_mv_per_rad", origin, key)
            if gain == 0.0:
                raise ParameterError(f"{origin}: {key}.gain_mv_per_rad: must not be zero")
            channels[ch] = ChannelCalibration(
                ch, str(c.get("signal", STRAIN_SIGNALS[ch])),
                _number(c, "offset_mv", origin, key, 0.0), gain, str(c.get("source", source)),
            )
        missing = [ch for ch in TWIST_CHANNELS if ch not in channels]
        if missing:
            raise ParameterError(f"{origin}: channels: missing {', '.join(missing)}")
        accel: dict[str, AccelCalibration] = {}
        acc = d.get("accel", {})
        if not isinstance(acc, Mapping):
            raise ParameterError(f"{origin}: accel: expected a table")
        for sig, a in acc.items():
            key = f"accel.{sig}"
            if not isinstance(a, Mapping) or not isinstance(a.get("dof"), str):
                raise ParameterError(f"{origin}: {key}.dof: missing (coordinate name)")
            r = _number(a, "radius_m", origin, key)
            if not r > 0:
                raise ParameterError(f"{origin}: {key}.radius_m: must be positive")
            accel[sig] = AccelCalibration(sig, a["dof"], r, _number(a, "sign", origin, key, 1.0),
                                          bool(a.get("radius_is_arm", False)))
        info = d.get("info", {})
        return cls(channels, accel, source, dict(info) if isinstance(info, Mapping) else {})

    def save(self, path: str | Path) -> Path:
        """Write as JSON (``.json``) or TOML (any other suffix); returns the path."""
        p = Path(path)
        d = self.to_dict()
        try:
            if p.suffix.lower() == ".json":
                p.write_text(json.dumps(d, indent=2, allow_nan=False) + "\n")
            else:
                p.write_text(_to_toml(d))
        except OSError as exc:
            raise ParameterError(f"{p}: cannot write the sensor map: {exc.strerror}") from exc
        return p


def _number(d: Mapping[str, Any], name: str, origin: str, key: str,
            default: float | None = None) -> float:
    if name not in d:
        if default is None:
            raise ParameterError(f"{origin}: {key}.{name}: missing")
        return default
    v = d[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ParameterError(f"{origin}: {key}.{name}: expected a finite number, got {v!r}")
    return float(v)


def _jsonable(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v if x is not None) + "]"
    return json.dumps(str(v))


def _to_toml(d: Mapping[str, Any], prefix: str = "") -> str:
    """Minimal TOML writer for the map's nested tables of scalars and lists (None dropped)."""
    lines: list[str] = []
    tables: list[tuple[str, Mapping[str, Any]]] = []
    for k, v in d.items():
        if isinstance(v, Mapping):
            tables.append((f"{prefix}{k}", v))
        elif v is not None:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for name, t in tables:
        out += f"\n[{name}]\n" + _to_toml(t, f"{name}.")
    return out


def load_sensor_map(path: str | Path) -> SensorMap:
    """Read a sensor map from TOML or JSON (by suffix); errors name the file and the key."""
    p = Path(path)
    if not p.exists():  # the usual mistake, said plainly
        raise ParameterError(f"{p}: no such sensor map file")
    if p.suffix.lower() == ".json":
        try:
            d = json.loads(read_text(p, "sensor map file"))
        except json.JSONDecodeError as exc:
            raise ParameterError(f"{p}: not valid JSON: {exc}") from exc
    else:
        d = read_toml(p, "sensor map file")
    m = SensorMap.from_dict(d, origin=str(p))
    if "source" not in d:
        m = replace(m, source=str(p))
    return m


def nominal_sensor_map() -> SensorMap:
    """The datasheet map shipped in ``twin/model/params/sensors.toml``."""
    return load_sensor_map(NOMINAL_PATH)


# -- calibration from a recording -------------------------------------------------------------


def _model_twists(system: System, theta_rad: FloatArray) -> dict[str, float]:
    return {ch: float(system.channel("twist_" + ch).evaluate(theta_rad)) for ch in TWIST_CHANNELS}


def _windows(measured: MeasuredTest, system: System,
             setup: ExperimentSetup) -> tuple[tuple[float, float], tuple[float, float],
                                              FloatArray, FloatArray]:
    """Pre and post windows (s from the release), the after-release equilibrium theta, and
    the STRAIN t_s."""
    t = measured.t_s(STRAIN_MESSAGE)
    theta_after, state_after = static_equilibrium(system, setup.torque_after_nm)
    f1 = first_mode_hz(system, state_after)
    t_end = float(t[-1])
    n_cycles = max(1, math.floor(POST_MAX_S * f1))
    post = (t_end - n_cycles / f1, t_end)
    if post[0] < POST_MIN_START_S:
        n_cycles = math.floor((t_end - POST_MIN_START_S) * f1)
        if n_cycles < 1:
            raise ExperimentError(
                f"{measured.source}: recording ends {t_end:.2f} s after the release; need at "
                f"least {POST_MIN_START_S + 1 / f1:.2f} s for the post-release rest level")
        post = (t_end - n_cycles / f1, t_end)
    pre = (max(float(t[0]), -PRE_WINDOW_S), -PRE_GAP_S)
    return pre, post, theta_after, t


def _mean_in(t: FloatArray, v: FloatArray, win: tuple[float, float], what: str) -> float:
    sel = (t >= win[0]) & (t <= win[1]) & np.isfinite(v)
    if sel.sum() < 10:
        raise ExperimentError(f"{what}: fewer than 10 samples in [{win[0]:.3f}, {win[1]:.3f}] s")
    return float(np.mean(v[sel]))


def calibrate_from_load_step(measured: MeasuredTest, system: System, setup: ExperimentSetup,
                             base: SensorMap | None = None) -> SensorMap:
    """Gains and offsets from the released load step (see module doc).

    ``base`` supplies the accelerometer mappings (default :func:`nominal_sensor_map`).

    Raises
    ------
    ExperimentError : the setup releases no load, or a window has too few samples.
    """
    base = base or nominal_sensor_map()
    before = _model_twists(system, setup.theta0_rad)
    pre, post, theta_after, t = _windows(measured, system, setup)
    after = _model_twists(system, theta_after)
    block = measured.block(STRAIN_MESSAGE)
    channels: dict[str, ChannelCalibration] = {}
    levels: dict[str, dict[str, float]] = {}
    for ch in TWIST_CHANNELS:
        step_rad = before[ch] - after[ch]
        if abs(step_rad) < 1e-9:
            raise ExperimentError(f"{measured.source}: experiment {setup.name!r} releases no "
                                  f"load on {ch} (model twist step {step_rad:.3g} rad)")
        sig = STRAIN_SIGNALS[ch]
        v = block.unclipped(sig)
        m_pre = _mean_in(t, v, pre, f"{measured.source}: {sig} pre-release level")
        m_post = _mean_in(t, v, post, f"{measured.source}: {sig} post-release level")
        gain = (m_pre - m_post) / step_rad
        if gain == 0.0:
            raise ExperimentError(f"{measured.source}: {sig} shows no load step")
        channels[ch] = ChannelCalibration(ch, sig, m_pre - gain * before[ch], gain, "load step")
        levels[ch] = {"pre_mv": m_pre, "post_mv": m_post, "model_before_rad": before[ch],
                      "model_after_rad": after[ch]}
    # the gains divide by the model's static twist step: a stiffness error of the model lands
    # in them and hides from the comparison
    info = {"method": "load step", "model_dependent": True, "pre_window_s": list(pre),
            "post_window_s": list(post), "levels": levels}
    return SensorMap(channels, dict(base.accel), f"load step in {measured.source}", info)


def calibrate_at_rest(measured: MeasuredTest, system: System, setup: ExperimentSetup,
                      base: SensorMap | None = None) -> SensorMap:
    """Offsets from the end-of-recording rest level, gains from ``base`` (default nominal)."""
    base = base or nominal_sensor_map()
    _, post, theta_after, t = _windows(measured, system, setup)
    after = _model_twists(system, theta_after)
    block = measured.block(STRAIN_MESSAGE)
    channels: dict[str, ChannelCalibration] = {}
    levels: dict[str, dict[str, float]] = {}
    for ch in TWIST_CHANNELS:
        cal = base.calibration(ch)
        v = block.unclipped(cal.signal)
        m_post = _mean_in(t, v, post, f"{measured.source}: {cal.signal} rest level")
        channels[ch] = replace(cal, offset_mv=m_post - cal.gain_mv_per_rad * after[ch],
                               source=f"gain {cal.source}, offset at rest")
        levels[ch] = {"post_mv": m_post, "model_after_rad": after[ch]}
    info = {"method": "rest level", "post_window_s": list(post), "levels": levels}
    return SensorMap(channels, dict(base.accel), f"{base.source} gains, rest offsets", info)


def calibrate_with_gauges(measured: MeasuredTest, system: System, setup: ExperimentSetup,
                          gauges: Mapping[str, GaugeCalibration],
                          fallback: SensorMap) -> SensorMap:
    """``fallback`` with the gauges of a rig file's known (shunt, dead-weight) calibration put
    in: their gains as given, their offsets as given or, when absent, from the rest level at
    the end of the recording (as :func:`calibrate_at_rest`). Channels without one keep the
    fallback's (the load step: model-dependent)."""
    channels = dict(fallback.channels)
    levels: dict[str, dict[str, float]] = {}
    rest: tuple[tuple[float, float], FloatArray, dict[str, float]] | None = None
    block = measured.block(STRAIN_MESSAGE)
    for ch, g in gauges.items():
        sig = fallback.calibration(ch).signal
        offset, src = g.offset_mv, g.source
        if offset is None:
            if rest is None:
                _, post, theta_after, t = _windows(measured, system, setup)
                rest = (post, t, _model_twists(system, theta_after))
            post, t, after = rest
            m_post = _mean_in(t, block.unclipped(sig), post, f"{measured.source}: {sig} rest level")
            offset = m_post - g.gain_mv_per_rad * after[ch]
            src = f"{g.source}, offset at rest"
            levels[ch] = {"post_mv": m_post, "model_after_rad": after[ch]}
        channels[ch] = ChannelCalibration(ch, sig, offset, g.gain_mv_per_rad, src)
    fallback_used = [ch for ch in TWIST_CHANNELS if ch not in gauges]
    info: dict[str, Any] = {
        "method": "rig file", "known": {ch: g.source for ch, g in gauges.items()},
        "model_dependent": bool(fallback_used) and bool(fallback.info.get("model_dependent")),
        "fallback_channels": fallback_used, "levels": levels,
    }
    if fallback_used:
        info["fallback"] = _jsonable(fallback.info)
    known = ", ".join(f"{ch} {g.source}" for ch, g in gauges.items())
    source = known + (f"; {', '.join(fallback_used)} from {fallback.source}"
                      if fallback_used else "")
    return SensorMap(channels, dict(fallback.accel), source, info)
