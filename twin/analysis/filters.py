"""Butterworth design, zero-phase second-order-section filtering and the median filter of the
metrics, in numpy and ``scipy.linalg`` (pure numerics, no I/O).

Why not ``scipy.signal``: importing it costs about 1.2 s of CPU and 50 MB (scipy 1.17 parses
hundreds of docstrings at import, and it pulls in ``scipy.stats``), which alone was most of a
one-test ``rigtwin replay``. The functions here follow ``scipy.signal``'s definitions
(``butter(..., output="sos")``, ``sosfiltfilt`` with its default odd padding, ``medfilt`` with
zero padding); ``tests/twin/analysis/test_filters.py`` compares them with it.

Each section's recursion ``y[n] = r[n] - a1 y[n-1] - a2 y[n-2]`` is a unit lower-triangular
banded system, solved by LAPACK's forward substitution (``dtbtrs``) in one call, so no Python
loop runs per sample.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg.lapack
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def butter_sos(order: int, cutoff_hz: float | tuple[float, float], btype: str,
               fs_hz: float) -> FloatArray:
    """Digital Butterworth filter as second-order sections, shape (n_sections, 6) rows
    ``[b0, b1, b2, 1, a1, a2]`` (``scipy.signal.butter(order, cutoff_hz, btype, fs=fs_hz,
    output="sos")``); ``btype`` "lowpass" (one cut-off) or "bandpass" (two)."""
    if order < 1:
        raise ValueError(f"filter order {order} must be >= 1")
    wn = np.atleast_1d(np.asarray(cutoff_hz, dtype=float)) * 2.0 / fs_hz
    if np.any(wn <= 0) or np.any(wn >= 1):
        raise ValueError(f"cut-off {cutoff_hz} Hz must lie in (0, {fs_hz / 2}) Hz (Nyquist)")
    warped = 4.0 * np.tan(np.pi * wn / 2.0)  # pre-warped for the bilinear map at fs = 2
    p: ComplexArray = -np.exp(1j * np.pi * np.arange(-order + 1, order, 2) / (2 * order))
    if btype == "lowpass" and wn.size == 1:
        p, n_zeros_at_origin, k = p * warped[0], 0, float(warped[0]) ** order
    elif btype == "bandpass" and wn.size == 2:
        bw = float(warped[1] - warped[0])
        wo = math.sqrt(float(warped[0] * warped[1]))
        p_lp = p * bw / 2.0
        root = np.sqrt(p_lp**2 - wo**2)
        p, n_zeros_at_origin, k = np.concatenate((p_lp + root, p_lp - root)), order, bw**order
    else:
        raise ValueError(f"filter type {btype!r} with {wn.size} cut-off(s): expected lowpass "
                         "with one or bandpass with two")
    # bilinear transform (fs = 2): analog zeros at the origin go to z = +1, those at infinity
    # (one per pole beyond the zeros) to z = -1
    z = np.concatenate((np.ones(n_zeros_at_origin), -np.ones(p.size - n_zeros_at_origin)))
    k *= float(np.real(4.0**n_zeros_at_origin / np.prod(4.0 - p)))
    return _zpk_to_sos(z, (4.0 + p) / (4.0 - p), k)


def _zpk_to_sos(z: FloatArray, p: ComplexArray, k: float) -> FloatArray:
    """Real zeros z and conjugate-paired poles p into sections as scipy's "nearest" pairing
    does: an odd count padded with a pole and a zero at the origin; the pole nearest the unit
    circle (with its conjugate, or the next such real pole) and the real zeros nearest to it
    fill the last section, and so on; the gain goes into the first section."""
    if p.size % 2:
        p, z = np.append(p, 0.0), np.append(z, 0.0)
    poles = [complex(q) for q in sorted(p[p.imag > 0], key=lambda q: q.real)]
    poles += [complex(r) for r in np.sort(np.real(p[p.imag == 0]))]
    zeros = sorted(z.tolist())
    n_sec = p.size // 2
    sos = np.zeros((n_sec, 6))

    def worst(cands: list[complex]) -> int:
        return int(np.argmin([abs(1.0 - abs(q)) for q in cands]))

    def nearest_zero(to: complex) -> float:
        return zeros.pop(int(np.argmin([abs(zz - to) for zz in zeros])))

    for si in range(n_sec - 1, -1, -1):
        p1 = poles.pop(worst(poles))
        if p1.imag == 0.0:
            reals = [i for i, q in enumerate(poles) if q.imag == 0.0]
            p2 = poles.pop(reals[worst([poles[i] for i in reals])])
        else:
            p2 = p1.conjugate()
        z1 = nearest_zero(p1)
        if zeros:
            z2 = nearest_zero(p1)
            b = [1.0, -(z1 + z2), z1 * z2]
        else:
            b = [0.0, 1.0, -z1]
        sos[si] = [*b, 1.0, -(p1 + p2).real, (p1 * p2).real]
    sos[0, :3] *= k
    return sos


def _section(sec: FloatArray, x: FloatArray, level: float) -> FloatArray:
    """One section over x, shape (n,), starting at rest at the steady state of a constant
    input ``level`` (what ``sosfilt_zi`` scaled by the level gives)."""
    b0, b1, b2, a0, a1, a2 = (float(c) for c in sec)
    b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
    y_past = level * (b0 + b1 + b2) / (1.0 + a1 + a2)
    xp = np.concatenate(([level, level], x))
    r = b0 * xp[2:] + b1 * xp[1:-1] + b2 * xp[:-2]
    r[0] -= (a1 + a2) * y_past
    if r.size > 1:
        r[1] -= a2 * y_past
    n = r.size
    ab = np.empty((3, n))
    ab[0] = 1.0
    ab[1] = a1
    ab[2] = a2
    y, info = scipy.linalg.lapack.dtbtrs(ab, r.reshape(n, 1), uplo="L", trans="N", diag="U")
    if info != 0:  # cannot happen for a unit diagonal; guards a wrong call
        raise ValueError(f"banded forward substitution failed (LAPACK info {info})")
    return np.asarray(y[:, 0], dtype=np.float64)


def _cascade(sos: FloatArray, x: FloatArray, level: float) -> FloatArray:
    y = x
    for sec in sos:
        gain = float((sec[0] + sec[1] + sec[2]) / (sec[3] + sec[4] + sec[5]))
        y = _section(sec, y, level)
        level *= gain
    return y


def sosfiltfilt(sos: FloatArray, x: FloatArray) -> FloatArray:
    """Zero-phase filtering (forward, then backward) with odd extension at both ends and
    steady-state starts, as ``scipy.signal.sosfiltfilt(sos, x)``; shape (n,) -> (n,)."""
    x = np.asarray(x, dtype=np.float64)
    trivial = min(int(np.sum(sos[:, 2] == 0)), int(np.sum(sos[:, 5] == 0)))
    pad = 3 * (2 * len(sos) + 1 - trivial)
    if x.ndim != 1 or x.size <= pad:
        raise ValueError(f"signal of shape {x.shape}: needs one axis longer than {pad} samples "
                         "(the filter's padding)")
    ext = np.concatenate((2 * x[0] - x[pad:0:-1], x, 2 * x[-1] - x[-2:-pad - 2:-1]))
    y = _cascade(sos, ext, float(ext[0]))
    y = _cascade(sos, y[::-1].copy(), float(y[-1]))[::-1]
    return np.ascontiguousarray(y[pad:-pad])


def medfilt(x: FloatArray, width: int) -> FloatArray:
    """Running median over an odd ``width``, zero-padded at both ends (``scipy.signal.medfilt``);
    shape (n,) -> (n,)."""
    if width < 1 or width % 2 == 0:
        raise ValueError(f"median width {width} must be odd and positive")
    x = np.asarray(x, dtype=np.float64)
    if width == 1:
        return x.copy()
    h = width // 2
    padded = np.concatenate((np.zeros(h), x, np.zeros(h)))
    # sorting the short windows is faster than np.median's partition, and as exact
    return np.ascontiguousarray(np.sort(sliding_window_view(padded, width), axis=1)[:, h])
