"""Peaks mode of the compiled exact kernel: the continuous maxima of linear outputs of a run.

A sweep needs the peaks of a few linear outputs ``y = out_c @ x + out_d @ dx/dt`` (twist channels,
the pinion acceleration; x = [theta; omega]) but no samples. Between two events every output has
the closed form ``y(tau) = Re(sum_j amp_j exp(lambda_j tau)) + p0 + p1 tau + p2 tau^2``, so
:func:`output_peaks`, called by :func:`twin.solvers.exact.kernel.run_loop` at the end of every
segment with that segment's coefficients, finds its maximum |y| directly: modal sub-sampling plus
Newton on y' (:func:`_segment_peak`), skipping a segment (or a block of it) whose bound cannot
beat the peak found so far. Nothing here does I/O.

numba's on-disk cache of a compiled function is keyed on its own source file only, so the kernel
module checks this file's stamp itself (:func:`twin.solvers.exact.kernel.refresh_peaks_cache`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_PEAK_REANCHOR = 64  # sub-samples between direct exp evaluations of the modal factors
_PEAK_STEP_RAD = 1.0  # sub-sampling step of a peak search, in radians of its dominant mode
_PEAK_MAX_SAMPLES = 4096  # per output and segment
_NEWTON_ITERS = 40


@numba.njit(cache=True)
def _cexp(lam: complex, tau: float) -> complex:
    """exp(lam tau) for finite lam tau: np.exp's value, with cos and sin side by side (LLVM
    fuses them into one sincos call; np.exp's special-value branches keep them apart)."""
    x = lam.imag * tau
    c = math.cos(x)
    s = math.sin(x)
    a = math.exp(lam.real * tau)
    return complex(a * c, a * s)


@numba.njit(cache=True)
def _peak_eval(nh: int, lam: np.ndarray, amp: np.ndarray, p0: float, p1: float, p2: float,
               tau: float) -> tuple[float, float, float]:
    """y, y', y'' at tau of y = Re(sum amp exp(lam tau)) + p0 + p1 tau + p2 tau^2."""
    y = p0 + tau * (p1 + tau * p2)
    yp = p1 + 2.0 * tau * p2
    ypp = 2.0 * p2
    for j in range(nh):
        z = amp[j] * _cexp(lam[j], tau)
        y += z.real
        z = z * lam[j]
        yp += z.real
        ypp += (z * lam[j]).real
    return y, yp, ypp


@numba.njit(cache=True)
def _segment_peak(nh: int, lam: np.ndarray, lam2: np.ndarray, amp: np.ndarray, aamp: np.ndarray,
                  p0: float, p1: float, p2: float, span: float, best: float, zs: np.ndarray,
                  e: np.ndarray) -> float:
    """max(best, max |y| on [0, span]): the output sub-sampled with a step of _PEAK_STEP_RAD of
    its curvature-weighted frequency, every sign change of y' refined by Newton (bisection
    safeguard) to the extremum; skipped when a bound on |y| cannot beat ``best``.
    lam2: |lam|^2; aamp: a work array (>= nh) for |amp|."""
    bound = abs(p0) + abs(p1) * span + abs(p2) * span * span
    curv = 2.0 * abs(p2)
    for j in range(nh):
        # max(1, exp(x)) is 1 for x <= 0 (every stable mode): no exp needed
        lr = lam[j].real
        aamp[j] = abs(amp[j])  # once: a hypot call, reused by every block's bound
        a = aamp[j] * (max(1.0, math.exp(lr * span)) if lr > 0.0 else 1.0)
        bound += a
        curv += a * lam2[j]
    if bound <= best:
        return best
    m = 1
    if curv > 0.0 and bound > 0.0:
        m = int(min(_PEAK_MAX_SAMPLES, math.ceil(span * math.sqrt(curv / bound) / _PEAK_STEP_RAD)))
        m = max(m, 1)
    h = span / m
    for j in range(nh):
        zs[j] = _cexp(lam[j], h)
    y_a, yp_a, _ = _peak_eval(nh, lam, amp, p0, p1, p2, 0.0)
    best = max(best, abs(y_a))
    pb = abs(p0) + abs(p1) * span + abs(p2) * span * span
    skip = False
    for j in range(nh):  # e[j] = amp_j exp(lam_j tau): by recursion, re-anchored
        e[j] = amp[j]
    for i in range(1, m + 1):
        tau_b = i * h
        if (i - 1) % _PEAK_REANCHOR == 0:
            # A block of samples whose bound (the modes decayed to its start) cannot beat
            # best is skipped: its end is re-anchored directly.
            bound = pb
            for j in range(nh):
                lr = lam[j].real
                bound += aamp[j] * math.exp(max(lr * (tau_b - h), lr * span))
            skip = bound <= best
        if skip:
            if i % _PEAK_REANCHOR != 0 and i != m:
                continue
            for j in range(nh):
                e[j] = amp[j] * _cexp(lam[j], tau_b)
        elif i % _PEAK_REANCHOR == 0 or i == m:
            for j in range(nh):
                e[j] = amp[j] * _cexp(lam[j], tau_b)
        else:
            for j in range(nh):
                e[j] = e[j] * zs[j]
        y_b = p0 + tau_b * (p1 + tau_b * p2)
        yp_b = p1 + 2.0 * tau_b * p2
        for j in range(nh):
            y_b += e[j].real
            yp_b += (e[j] * lam[j]).real
        best = max(best, abs(y_b))
        if not skip and yp_a * yp_b < 0.0 and max(abs(y_a), abs(y_b)) + curv * h * h / 8.0 > best:
            lo, hi = tau_b - h, tau_b
            g_lo = yp_a
            tau = lo - yp_a * h / (yp_b - yp_a)  # secant start
            for _ in range(_NEWTON_ITERS):
                y, yp, ypp = _peak_eval(nh, lam, amp, p0, p1, p2, tau)
                if (yp > 0.0) == (g_lo > 0.0):
                    lo, g_lo = tau, yp
                else:
                    hi = tau
                step = yp / ypp if ypp != 0.0 else 0.0
                nxt = tau - step
                if not lo < nxt < hi:
                    nxt = 0.5 * (lo + hi)
                if abs(nxt - tau) <= 1e-13 * h or hi - lo <= 1e-13 * h:
                    tau = nxt
                    break
                tau = nxt
            y, _, _ = _peak_eval(nh, lam, amp, p0, p1, p2, tau)
            best = max(best, abs(y))
        y_a, yp_a = y_b, yp_b
    return best


@numba.njit(cache=True)
def output_peaks(out_c: np.ndarray, out_d: np.ndarray, nh: int, lam_r: np.ndarray,
                 lam_i: np.ndarray, gr: np.ndarray, gi: np.ndarray, q2: np.ndarray, span: float,
                 peaks: np.ndarray, lam: np.ndarray, amp: np.ndarray, zs: np.ndarray,
                 es: np.ndarray) -> None:
    """peaks[k] = max(peaks[k], max |y_k| on [0, span]) for one segment of a run.

    The segment is ``x(tau) = q2[:, 0] + q2[:, 1] tau + q2[:, 2] tau^2 + Re((gr + i gi)
    exp(lambda tau))`` (gr, gi (2n, >= nh), q2 (2n, 3), lambda = lam_r + i lam_i (>= nh)), the
    outputs ``y_k = out_c[k] @ x + out_d[k] @ dx/dt`` (out_c, out_d (k, 2n)); lam, amp, zs, es
    are complex work arrays (>= nh)."""
    nk, n2 = out_c.shape
    work = np.empty(2 * nh)
    lam2 = work[:nh]
    aamp = work[nh:]
    for j in range(nh):
        lam[j] = complex(lam_r[j], lam_i[j])
        lam2[j] = abs(lam[j]) ** 2
    for k in range(nk):
        p0 = 0.0
        p1 = 0.0
        p2 = 0.0
        for j in range(nh):
            amp[j] = 0.0
        for row in range(n2):
            c, d = out_c[k, row], out_d[k, row]
            if c == 0.0 and d == 0.0:
                continue
            p0 += c * q2[row, 0] + d * q2[row, 1]
            p1 += c * q2[row, 1] + 2.0 * d * q2[row, 2]
            p2 += c * q2[row, 2]
            for j in range(nh):
                amp[j] += (c + d * lam[j]) * complex(gr[row, j], gi[row, j])
        peaks[k] = _segment_peak(nh, lam, lam2, amp, aamp, p0, p1, p2, span, peaks[k], zs, es)
