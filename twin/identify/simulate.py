"""The identification's data and simulations: each recording on the cost's grid
(:class:`FitData`: bridge mV per twist channel, low-passed bar accelerations) and the twin's
response to a set of parameter values (:class:`Simulations`, cached per value set).

Accelerometers. The bar-end accelerometers read ``sign * arm * theta''`` of the hub in absolute
units (m/s^2, the DBC's scale): unlike the bridges they need no gain, so they fix the scale of
the motion that the gauge gains, stiffnesses and inertias trade against each other. The
recorded ones ring at their mounting resonance (1-2 kHz) after the release and every impact,
which the twin does not model: both sides are low-passed (zero-phase, :data:`ACCEL_LOWPASS_HZ`)
and the first :data:`ACCEL_SKIP_S` after the release (the release knock) left out.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, sosfiltfilt

from twin.analysis.calibration import SensorMap
from twin.analysis.measured import STRAIN_MESSAGE, MeasuredTest
from twin.analysis.replay import angular_acceleration, twin_setup
from twin.analysis.rigfile import ACCEL_MESSAGE, GaugeCalibration
from twin.analysis.testrun import TWIST_CHANNELS
from twin.errors import TwinError
from twin.identify.params import IdentifyError, state_values, with_values, write_params
from twin.identify.rocking import RockingAnchor, rocking_twin
from twin.powertrain.models import get_model
from twin.solvers import cache
from twin.solvers.integrate import solve

FloatArray = NDArray[np.float64]

PRE_S = 0.2  # static level before the release in the cost (offsets, mean load)
BAR_ACCELS = ("bar_left_m_per_s2", "bar_right_m_per_s2")  # the hubs' (the pinion's rings)
ACCEL_LOWPASS_HZ = 40.0  # keeps the first and axle modes (1.4, 17 Hz), not the 1-2 kHz ringing
ACCEL_SKIP_S = 0.02  # the release knock and its filtered tail

#: simulated twist per channel (n,) (and bar acceleration per signal, m/s^2) and gain (mV/rad)
Sim = tuple[dict[str, FloatArray], dict[str, float]]


def lowpass(x: FloatArray, fs_hz: float, f_hz: float = ACCEL_LOWPASS_HZ) -> FloatArray:
    """Zero-phase 4th-order Butterworth low-pass of (n,) samples at ``fs_hz``."""
    if x.size < 30 or f_hz >= 0.45 * fs_hz:
        return x
    sos = butter(4, f_hz, fs=fs_hz, output="sos")
    out: FloatArray = sosfiltfilt(sos, x)
    return out


@dataclass(frozen=True)
class FitData:
    """One recording on the cost's grid: time (s from the release), bridge mV per channel and,
    when asked for, the low-passed bar accelerations (m/s^2) on the same grid."""

    measured: MeasuredTest
    t_s: FloatArray  # (n,)
    mv: dict[str, FloatArray]  # channel -> (n,)
    in_window: NDArray[np.bool_]  # (n,) after the release (the NRMSE samples)
    accel: dict[str, FloatArray] = field(default_factory=dict)  # signal -> (n,)
    accel_ok: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))


def fit_data(measured: MeasuredTest, window_s: tuple[float, float], grid_dt_s: float,
             sensor_map: SensorMap, with_accel: bool = False) -> FitData:
    """``measured`` on the cost grid; ``with_accel``: also its bar accelerometers (those the
    sensor map maps to a coordinate), low-passed at their own rate, then sampled on the grid."""
    t = measured.t_s(STRAIN_MESSAGE)
    # a rocking test is rocked by hand before its hands-off: no static level there
    rocking = measured.experiment == "rocking"
    lo = window_s[0] - PRE_S if window_s[0] <= 0 and not rocking else window_s[0]
    sel = np.flatnonzero((t >= lo) & (t <= window_s[1]))
    if sel.size < 50 or t[sel[-1]] < window_s[1] - 0.05:
        raise IdentifyError(f"{measured.source}: the recording does not cover the window "
                            f"{window_s[0]:g}-{window_s[1]:g} s after the release (--window)")
    dt = float(np.median(np.diff(t[sel])))
    sel = sel[::max(1, round(grid_dt_s / dt))]
    block = measured.block(STRAIN_MESSAGE)
    mv = {ch: np.asarray(block.signal(sensor_map.calibration(ch).signal)[sel], dtype=float)
          for ch in TWIST_CHANNELS}
    ok = np.all([np.isfinite(v) for v in mv.values()], axis=0)
    ts = t[sel][ok]
    accel: dict[str, FloatArray] = {}
    acc_block = measured.blocks.get(ACCEL_MESSAGE) if with_accel else None
    if acc_block is not None and acc_block.t_ns.size > 100:
        ta = (acc_block.t_ns - measured.release_t_ns) * 1e-9
        fs = 1.0 / float(np.median(np.diff(ta)))
        for sig in BAR_ACCELS:
            raw = acc_block.values.get(sig)
            if sig not in sensor_map.accel or raw is None:
                continue
            a = np.asarray(raw, dtype=float)
            good = np.isfinite(a)
            if good.sum() < 100:
                continue
            accel[sig] = np.interp(ts, ta[good], lowpass(a[good], fs))
    return FitData(measured, ts, {ch: v[ok] for ch, v in mv.items()}, ts >= max(window_s[0], 0.0),
                   accel, (ts >= ACCEL_SKIP_S) & (ts <= window_s[1]))


def _bar_accels(system: Any, setup: Any, res: Any, smap: SensorMap, d: FitData
                ) -> dict[str, FloatArray]:
    """The twin's bar accelerations on ``d``'s grid, low-passed as the recorded ones (zero
    before the release: the grid's pre-release samples are simulated at t = 0+)."""
    alpha = angular_acceleration(system, setup, res, np.arange(res.t_s.size))
    fs = 1.0 / float(np.median(np.diff(d.t_s)))
    out = {}
    for sig in d.accel:
        cal = smap.accel[sig]
        a = np.where(d.t_s < 0.0, 0.0, cal.sign * cal.radius_m * alpha[system.dof(cal.dof)])
        out[sig] = lowpass(a, fs)
    return out


class Simulations:
    """Simulations of the recordings for a set of model values (cached); a context manager
    owning the temporary directory of the parameter files it writes.

    ``anchors``: index in ``data`` -> a rocking test's :class:`RockingAnchor`; that recording's
    twin then starts from the anchor's state moved by the values ``state.<index>.<j>`` (see
    :func:`twin.identify.params.state_values`) instead of a new set-up per value set.
    """

    def __init__(self, doc: dict[str, Any], data: Sequence[FitData], window_s: tuple[float, float],
                 gauges: dict[str, GaugeCalibration] | None,
                 progress: Callable[[int], None] | None = None,
                 anchors: dict[int, RockingAnchor] | None = None) -> None:
        self.doc, self.data, self.window_s, self.gauges = doc, data, window_s, gauges
        self.progress = progress
        self.anchors = anchors or {}
        self._tmp = tempfile.TemporaryDirectory(prefix="rigtwin-identify-")
        self._cache: dict[tuple[tuple[str, float], ...],
                          list[tuple[dict[str, FloatArray], dict[str, float]]]] = {}
        # per cached run: the clearances whose far flank it reaches in some recording
        self._far: dict[tuple[tuple[str, float], ...], set[str]] = {}
        self.n_solves = 0
        self.solve_wall_s = 0.0
        self.setup_solves = 0  # a rocking test's: its hand and free-state fits, per set-up

    def __enter__(self) -> Simulations:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Remove the temporary parameter files; safe twice."""
        self._tmp.cleanup()

    def run(self, values: dict[str, float], data: Sequence[FitData] | None = None,
            doc: dict[str, Any] | None = None
            ) -> list[tuple[dict[str, FloatArray], dict[str, float]]]:
        """Per recording: simulated twist per channel (n,) and its calibrated gain (mV/rad)."""
        data = self.data if data is None else data
        key = tuple(sorted((k, v) for k, v in values.items() if not k.startswith("gain.")))
        if data is self.data and doc is None and key in self._cache:
            return self._cache[key]
        path = Path(self._tmp.name) / f"p{len(self._cache)}.toml"
        write_params(path, with_values(self.doc if doc is None else doc, values))
        out = []
        far: set[str] = set()
        system = None
        for i, d in enumerate(data):
            anchor = self.anchors.get(i) if data is self.data else None
            try:  # a rocking test from its free response (the hand torque is not measured)
                if anchor is not None:
                    system = system or get_model("rig", path)
                    ts = anchor.setup_for(system, state_values(values, i, anchor.n_state))
                elif d.measured.experiment == "rocking":
                    ts = rocking_twin(d.measured, path, self.gauges)
                else:
                    ts = twin_setup(d.measured, params_path=path, gauges=self.gauges)
            except TwinError as exc:
                raise IdentifyError(f"{d.measured.source}: the twin with {dict(key)}: {exc}"
                                    ) from exc
            self.setup_solves += int(ts.info.get("free_solves", 0))
            t_eval = np.clip(d.t_s, 0.0, self.window_s[1])
            w0 = time.perf_counter()
            res = solve(ts.system, ts.setup, t_eval_s=t_eval, duration_s=self.window_s[1])
            if anchor is not None:  # a one-off model: its solver (regime tables) goes now
                cache.evict(ts.system)
            self.solve_wall_s += time.perf_counter() - w0
            self.n_solves += 1
            if self.progress is not None:
                self.progress(1)
            st = np.asarray(res.states)
            for c, name in enumerate(res.clearance_names):  # both flanks touched
                flanks = {int(ts.setup.state0[c]), *(int(x) for x in np.unique(st[:, c]))}
                if {-1, 1} <= flanks:
                    far.add(name)
            twist = {ch: np.asarray(res.channels["twist_" + ch], dtype=float)
                     for ch in TWIST_CHANNELS}
            if d.accel:
                twist.update(_bar_accels(ts.system, ts.setup, res, ts.sensor_map, d))
            gains = {ch: ts.sensor_map.calibration(ch).gain_mv_per_rad for ch in TWIST_CHANNELS}
            out.append((twist, gains))
        if data is self.data and doc is None:
            self._cache[key] = out
            self._far[key] = far
        return out

    def far_flanks(self, values: dict[str, float]) -> set[str]:
        """The clearances whose far flank the twin with ``values`` reaches in some recording."""
        self.run(values)
        return self._far[tuple(sorted((k, v) for k, v in values.items()
                                      if not k.startswith("gain.")))]
