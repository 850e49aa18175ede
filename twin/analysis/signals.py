"""Signal primitives of the metrics (pure numerics, no I/O): the sample rate of a time base,
NaN filling, zero-phase Butterworth filters and the alternating extrema with hysteresis
(:mod:`twin.analysis.metrics` documents how they are used).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from twin.analysis.filters import butter_sos, sosfiltfilt

FloatArray = NDArray[np.float64]


def _fs(t_s: FloatArray) -> float:
    dt = float(np.median(np.diff(t_s)))
    if not dt > 0:
        raise ValueError("time base must increase")
    return 1.0 / dt


def _filled(x: FloatArray) -> FloatArray:
    """NaNs before the first finite sample set to it (a simulation starting at the release
    holds its initial state before), later NaNs linearly interpolated; shape (n,)."""
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    if not ok.any():
        return np.zeros_like(x)
    idx = np.arange(x.size)
    return np.asarray(np.interp(idx, idx[ok], x[ok]), dtype=np.float64)


def lowpass(t_s: FloatArray, x: FloatArray, cutoff_hz: float, order: int = 4) -> FloatArray:
    """Zero-phase Butterworth low-pass (second-order sections), shape (n,) -> (n,)."""
    fs = _fs(t_s)
    return sosfiltfilt(butter_sos(order, cutoff_hz, "lowpass", fs), _filled(x))


def bandpass(t_s: FloatArray, x: FloatArray, lo_hz: float, hi_hz: float,
             order: int = 3) -> FloatArray:
    """Zero-phase Butterworth band-pass, shape (n,) -> (n,)."""
    fs = _fs(t_s)
    return sosfiltfilt(butter_sos(order, (lo_hz, hi_hz), "bandpass", fs), _filled(x))


def extrema(t_s: FloatArray, x: FloatArray, t_min: float = -math.inf,
            t_max: float = math.inf, hysteresis: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """Alternating extrema of x in [t_min, t_max], sub-sample refined.

    Zig-zag search: a maximum counts once the signal has fallen more than ``hysteresis``
    below it (a minimum once it has risen that much above it), so wiggles smaller than that
    (noise, a flat lash stretch) make no extrema; the window's first sample is never one. Each
    is refined by the parabola through its sample and the two neighbours.

    Returns times (k,) and values (k,), maxima and minima alternating.
    """
    idx = np.flatnonzero((t_s >= t_min) & (t_s <= t_max) & np.isfinite(x))
    if idx.size < 3:
        return np.zeros(0), np.zeros(0)
    xs = x[idx]
    h = max(float(hysteresis), 0.0)
    found: list[int] = []
    trend = 0
    hi = lo = cand = 0
    for k in range(1, xs.size):
        v = xs[k]
        if trend == 0:  # no direction yet: the first move larger than h sets it
            hi = k if v > xs[hi] else hi
            lo = k if v < xs[lo] else lo
            if xs[hi] - v > h:
                trend, cand = -1, k
                if hi > 0:
                    found.append(hi)
            elif v - xs[lo] > h:
                trend, cand = 1, k
                if lo > 0:
                    found.append(lo)
        elif trend == 1:
            if v >= xs[cand]:
                cand = k
            elif xs[cand] - v > h:
                found.append(cand)
                trend, cand = -1, k
        elif v <= xs[cand]:
            cand = k
        elif v - xs[cand] > h:
            found.append(cand)
            trend, cand = 1, k
    times: list[float] = []
    values: list[float] = []
    for k in found:
        i = int(idx[k])
        if not 0 < i < x.size - 1:
            continue
        y0, y1, y2 = x[i - 1], x[i], x[i + 1]
        den = y0 - 2 * y1 + y2
        u = float(np.clip(0.5 * (y0 - y2) / den, -1.0, 1.0)) if den != 0 else 0.0
        dt = t_s[i + 1] - t_s[i] if u > 0 else t_s[i] - t_s[i - 1]
        times.append(float(t_s[i] + u * dt))
        values.append(float(y1 - 0.25 * (y0 - y2) * u))
    return np.array(times), np.array(values)
