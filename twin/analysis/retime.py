"""Sample times of a message without a counter, from its receive times and its nominal rate.

A node sampling at a fixed rate stamps nothing; the logger's receive time is the sample time
plus a latency that is never negative and jitters (bus arbitration, host scheduling, bursts
after a stall). With a counter the codec numbers the samples (:mod:`daq.codec`); without one,
:func:`retime_ns` numbers them from the times alone:

* each frame is one sample, ``n_k = k``, unless the *lasting* lateness says otherwise: the
  residual ``r_k = rx_k - n_k T`` of a late frame comes back down with the next prompt one,
  while a lost sample raises every later residual by ``T``. So the suffix minimum of ``r``
  (the lowest later residual) steps up by whole periods exactly at the losses, and its steps
  give the missing samples;
* a node clock a little off nominal tilts the residuals: the period is first corrected by the
  slope of their lower envelope (median over neighbouring block minima, robust to the loss
  steps);
* the time axis is the lower envelope ``t_k = a + n_k T``, ``a`` the smallest
  ``rx_k - n_k T``: what the least-delayed frame says (the minimum-delay anchor of the codec,
  for a whole recording at once).

Numerical core only: arrays in, arrays out, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Retimed:
    """Sample times from receive times.

    Attributes
    ----------
    t_ns : (n,) int64 sample times on the nominal grid (lower envelope of the receive times)
    index : (n,) int64 sample number of each frame (0 first; jumps where samples are missing)
    missing : samples lost (``index[-1] + 1 - n``)
    period_ns : the period used (nominal, refined on the recording)
    max_latency_ns : largest receive time after its sample time
    """

    t_ns: IntArray
    index: IntArray
    missing: int
    period_ns: float
    max_latency_ns: int


def _numbering(r: NDArray[np.float64], period: float) -> IntArray:
    """Missing samples before each frame from the residuals ``r`` (drift removed)."""
    env = np.minimum.accumulate(r[::-1])[::-1]  # lowest residual from k on
    lost = np.maximum(np.round((env - env[0]) / period), 0.0)
    return np.asarray(np.maximum.accumulate(lost), dtype=np.int64)


def _drift_per_sample(r: NDArray[np.float64]) -> float:
    """Slope of the lower envelope of ``r``: the median slope between neighbouring block
    minima, so a few loss steps (and the latency spikes) do not bend it."""
    block = 256
    nb = r.size // block
    if nb < 3:
        return 0.0
    idx = np.array([b * block + int(np.argmin(r[b * block:(b + 1) * block]))
                    for b in range(nb)], dtype=np.float64)
    mins = r[idx.astype(np.int64)]
    # neighbouring blocks only: a loss step then bends one or two slopes of many, not every
    # slope across it
    return float(np.median(np.diff(mins) / np.diff(idx)))


def retime_ns(rx_t_ns: IntArray, rate_hz: float) -> Retimed:
    """Sample times of frames received at ``rx_t_ns`` (sorted, (n,)) from a node sampling at
    ``rate_hz`` (see module doc)."""
    rx_i = np.asarray(rx_t_ns, dtype=np.int64)
    period = 1e9 / rate_hz if rate_hz > 0 else float("nan")
    if rx_i.size < 2 or not rate_hz > 0:
        return Retimed(rx_i.copy(), np.arange(rx_i.size, dtype=np.int64), 0, period, 0)
    base = int(rx_i[0])
    rx = (rx_i - base).astype(np.float64)
    k = np.arange(rx.size, dtype=np.float64)
    # a clock off nominal tilts the residuals; a tilt of more than 1 % is a wrong rate
    drift = float(np.clip(_drift_per_sample(rx - k * period), -0.01 * period, 0.01 * period))
    period += drift
    n = k + _numbering(rx - k * period, period)
    offset = float(np.min(rx - n * period))
    t = base + np.round(offset + n * period).astype(np.int64)
    n_i = n.astype(np.int64)
    return Retimed(t, n_i, int(n_i[-1] + 1 - n_i.size), period, int(np.max(rx_i - t)))
