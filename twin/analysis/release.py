"""When the masses were released, from the recorded data.

Release time. The recorder marks the release from the 50 Hz RIG_STATUS magnet falling edge, so
its ``release``/``trigger`` event can be up to one status period (20 ms) late. The release is
refined from the 2 kHz data (:func:`refine_release`):

* bar-end accelerometers: the bar springs back the instant the magnet lets go, a step of tens of
  m/s^2 in one sample. The first sample whose step from its predecessor exceeds a threshold
  (a multiple of the robust noise of the sample-to-sample differences before the search window)
  and that stays beyond it for a minimum run is the first one after the release; the release
  is put halfway between it and its predecessor (the best estimate of an instant known to lie
  in that interval).
* strain departure (used when no bar accelerometer is recorded or no onset is found): after a
  load step the twist leaves its pre-release level quadratically in time (constant initial
  acceleration), so ``sqrt(|strain - level|)`` grows linearly; a line fitted to it over the first
  few ms after the departure, extrapolated back to zero, gives the release.

The accelerometer onset wins whenever one is seen, whatever the status edge says (a foreign
rig's edge may lead or lag the drop); :class:`ReleaseEstimate` says which method gave the
release and how sure it is. Both estimates and the raw status-edge time are kept
(``MeasuredTest.release_estimates_ns``, ``release_raw_t_ns`` of :mod:`twin.analysis.measured`).

Without any mark (no release event, no magnet edge: a rig without a status message)
:func:`coarse_release_ns` finds the release in the whole recording first, and the same
refinement runs around it.

Numerical core: blocks of arrays in, times out, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from twin.analysis.rigfile import ACCEL_MESSAGE, STATUS_MESSAGE, STRAIN_MESSAGE
from twin.errors import MeasurementError

if TYPE_CHECKING:
    from twin.analysis.measured import SignalBlock

FloatArray = NDArray[np.float64]

BAR_ACCEL_SIGNALS: tuple[str, ...] = ("bar_left_m_per_s2", "bar_right_m_per_s2")
STRAIN_SIGNAL_NAMES: tuple[str, ...] = ("axle_left_mV", "axle_right_mV", "output_shaft_mV")

# -- release refinement -----------------------------------------------------------------------

#: the status edge lags the release by at most one 50 Hz period; a little margin on both sides
SEARCH_BEFORE_S = 0.025
#: a foreign rig's status edge may also lead the drop by several ms (issue 14: 2.9 ms)
SEARCH_AFTER_S = 0.02
BASELINE_S = 0.2
DEPARTURE_LATE_S = 0.008


def _robust_sigma(x: FloatArray) -> float:
    if x.size == 0:
        return math.nan
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def accel_onsets_ns(block: SignalBlock, raw_ns: int, signals: Iterable[str] = BAR_ACCEL_SIGNALS,
                    *, k_sigma: float = 12.0, min_step: float = 20.0, min_run: int = 2
                    ) -> dict[str, int]:
    """Per-channel release from the bar-accelerometer knock (see module doc), by signal name.

    The threshold is noise-aware: ``k_sigma`` robust sigmas of the sample-to-sample steps in
    the :data:`BASELINE_S` before the search window, at least ``min_step`` (signal unit,
    m/s^2: the knock is tens of m/s^2 in one sample, far above both the noise and any rocking
    motion). A candidate step counts only if the signal then stays beyond the threshold from
    its level before the step (median of 4 samples) for ``min_run`` samples: one corrupted
    sample or a noise spike does not make a release.
    """
    t = block.t_ns
    lo = raw_ns - round(SEARCH_BEFORE_S * 1e9)
    hi = raw_ns + round(SEARCH_AFTER_S * 1e9)
    out: dict[str, int] = {}
    for name in signals:
        v = block.values.get(name)
        if v is None or v.size < min_run + 2:
            continue
        d = np.diff(v)
        base = (t[1:] >= lo - round(BASELINE_S * 1e9)) & (t[1:] < lo)
        sigma = _robust_sigma(d[base & np.isfinite(d)])
        thr = max(k_sigma * sigma if math.isfinite(sigma) else 0.0, min_step)
        cand = np.flatnonzero((t[1:] >= lo) & (t[1:] <= hi) & (np.abs(d) > thr))
        for c in cand:
            k = int(c) + 1  # first sample after the release
            # against the median of the samples before the step: the fall back from a
            # one-sample spike is a step too, but not away from the level before the spike
            run = v[k:k + min_run] - np.median(v[max(0, k - 4):k])
            if run.size == min_run and bool(np.all(np.abs(run) > thr)):
                out[name] = int((t[k - 1] + t[k]) // 2)
                break
    return out


def accel_onset_ns(block: SignalBlock, raw_ns: int, signals: Iterable[str] = BAR_ACCEL_SIGNALS,
                   *, k_sigma: float = 12.0, min_step: float = 20.0) -> int | None:
    """Release from the bar-accelerometer knock: the earliest channel's onset
    (:func:`accel_onsets_ns`), or None if no channel shows one."""
    found = accel_onsets_ns(block, raw_ns, signals, k_sigma=k_sigma, min_step=min_step)
    return min(found.values()) if found else None


def strain_departure_ns(block: SignalBlock, raw_ns: int,
                        signals: Iterable[str] = STRAIN_SIGNAL_NAMES, *, k_sigma: float = 8.0,
                        fit_s: float = 0.004) -> int | None:
    """Release back-extrapolated from the strain departure (median over channels), or None
    (see :func:`strain_departures_ns`)."""
    found = strain_departures_ns(block, raw_ns, signals, k_sigma=k_sigma, fit_s=fit_s)
    return int(np.median(found)) if found else None


def strain_departures_ns(block: SignalBlock, raw_ns: int,
                         signals: Iterable[str] = STRAIN_SIGNAL_NAMES, *, k_sigma: float = 8.0,
                         fit_s: float = 0.004) -> list[int]:
    """Per-channel releases back-extrapolated from the strain departure.

    The pre-release level is a straight line fitted over :data:`BASELINE_S` before the search
    window (so a slow drift is allowed); the departure is the first sample in the window from
    which |strain - level| stays above ``k_sigma`` noise for 3 samples; ``sqrt(|dev|)`` over
    ``fit_s`` from there is fitted with a line whose zero is the estimate.
    """
    t = block.t_ns
    lo = raw_ns - round(SEARCH_BEFORE_S * 1e9)
    hi = raw_ns + round(SEARCH_AFTER_S * 1e9)
    # a small step needs a few ms to rise out of the noise: look for it a little longer, but
    # its back-extrapolated start must fall inside the search window
    hi_seen = hi + round(DEPARTURE_LATE_S * 1e9)
    base = (t >= lo - round(BASELINE_S * 1e9)) & (t < lo)
    estimates: list[int] = []
    if base.sum() < 20:
        return estimates
    for name in signals:
        v = block.values.get(name)
        if v is None:
            continue
        tb = (t[base] - lo) * 1e-9
        coef = np.polyfit(tb, v[base], 1)
        dev = v - np.polyval(coef, (t - lo) * 1e-9)
        sigma = _robust_sigma(dev[base])
        if not sigma > 0:
            continue
        above = np.abs(dev) > k_sigma * sigma
        idx = np.flatnonzero((t >= lo) & (t <= hi_seen) & above)
        start = next((int(i) for i in idx if i + 2 < t.size and above[i + 1] and above[i + 2]),
                     None)
        if start is None:
            continue
        sel = (t >= t[start]) & (t <= t[start] + round(fit_s * 1e9))
        sel &= np.sign(dev) == np.sign(dev[start])
        if sel.sum() < 3:
            continue
        ts = (t[sel] - t[start]) * 1e-9
        a, b = np.polyfit(ts, np.sqrt(np.abs(dev[sel])), 1)
        if not a > 0:
            continue
        t0 = -b / a  # seconds from the departure sample (negative: before it)
        est = int(t[start]) + round(t0 * 1e9)
        if -0.01 < t0 <= 0.0005 and lo <= est <= hi:  # a genuine quadratic onset
            estimates.append(est)
    return estimates


@dataclass(frozen=True)
class ReleaseEstimate:
    """The release instant a recording gives, how it was found and how sure it is.

    Attributes
    ----------
    t_ns : the release (recorded time)
    method : ``bar accelerometer onset``, ``strain departure`` or the raw mark's label
    estimates_ns : every estimate found, by method (the raw mark included)
    uncertainty_ns : half-width of the interval the release lies in: half a sample interval
        (the onset is known only to fall between two samples) plus half the spread of the
        channels' estimates for the accelerometer and strain methods; one status period for
        a status edge (the 50 Hz message can be that far off)
    """

    t_ns: int
    method: str
    estimates_ns: dict[str, int]
    uncertainty_ns: int


def _median_dt_ns(block: SignalBlock | None, default_ns: int) -> int:
    if block is None or block.t_ns.size < 2:
        return default_ns
    return int(np.median(np.diff(block.t_ns)))


def estimate_release(blocks: dict[str, SignalBlock], raw_ns: int, *,
                     raw_label: str = "status edge") -> ReleaseEstimate:
    """Refined release time, its method, every estimate found and the uncertainty.

    The accelerometer onset wins whenever a bar accelerometer shows one (the paper's rig
    triggers from the bar-end accelerometer); the strain departure is the fallback when none
    does; the raw status edge the last resort.
    """
    estimates: dict[str, int] = {raw_label: raw_ns}
    acc = blocks.get(ACCEL_MESSAGE)
    if acc is not None:
        onsets = accel_onsets_ns(acc, raw_ns)
        if onsets:
            ns = sorted(onsets.values())
            estimates["bar accelerometer onset"] = ns[0]
            half = _median_dt_ns(acc, 500_000) // 2
            return ReleaseEstimate(ns[0], "bar accelerometer onset", _with_strain(
                estimates, blocks, raw_ns), half + (ns[-1] - ns[0]) // 2)
    strain = blocks.get(STRAIN_MESSAGE)
    if strain is not None:
        found = strain_departures_ns(strain, raw_ns)
        if found:
            est = int(np.median(found))
            estimates["strain departure"] = est
            half = _median_dt_ns(strain, 500_000) // 2
            return ReleaseEstimate(est, "strain departure", estimates,
                                   half + (max(found) - min(found)) // 2)
    period = _median_dt_ns(blocks.get(STATUS_MESSAGE), 20_000_000)
    return ReleaseEstimate(raw_ns, raw_label, estimates, period)


def _with_strain(estimates: dict[str, int], blocks: dict[str, SignalBlock],
                 raw_ns: int) -> dict[str, int]:
    """The strain departure too, for the record (it is not used when the onset is seen)."""
    strain = blocks.get(STRAIN_MESSAGE)
    e = strain_departure_ns(strain, raw_ns) if strain is not None else None
    return estimates if e is None else {**estimates, "strain departure": e}


def refine_release(blocks: dict[str, SignalBlock], raw_ns: int, *,
                   raw_label: str = "status edge") -> tuple[int, str, dict[str, int]]:
    """:func:`estimate_release` as (time, method, estimates)."""
    r = estimate_release(blocks, raw_ns, raw_label=raw_label)
    return r.t_ns, r.method, r.estimates_ns


#: a bar-accelerometer step (m/s^2 in one sample) below this is no knock (coarse_release_ns)
KNOCK_MIN_STEP = 20.0
#: a test's own lash impacts and ringing follow its knock within this; tests are further apart
KNOCK_GROUP_S = 3.0
#: ... and after it, as long as its steps come less than this apart (a bar rings on)
KNOCK_QUIET_S = 1.0


def knock_times_ns(block: SignalBlock, signals: Iterable[str] = BAR_ACCEL_SIGNALS,
                   group_s: float = KNOCK_GROUP_S) -> list[int]:
    """Every release knock in a bar-accelerometer block holding many tests: steps of at least
    :data:`KNOCK_MIN_STEP` start a test, whose steps within ``group_s`` of its start, or less
    than :data:`KNOCK_QUIET_S` after the one before, are its own (impacts, ringing); each
    test's knock is its first step of at least half its largest, as :func:`coarse_release_ns`
    takes for one test. Sorted sample times."""
    t = block.t_ns
    steps = np.zeros(max(t.size - 1, 0))
    for name in signals:
        v = block.values.get(name)
        if v is not None and v.size > 1:
            d = np.abs(np.diff(v))
            d[~np.isfinite(d)] = 0.0
            steps = np.maximum(steps, d)
    cand = np.flatnonzero(steps >= KNOCK_MIN_STEP)
    t_c = t[cand + 1]
    group_ns, quiet_ns = round(group_s * 1e9), round(KNOCK_QUIET_S * 1e9)
    starts = [0]
    for i in range(1, cand.size):  # a release comes from rest: ringing steps chain on
        if t_c[i] - t_c[starts[-1]] >= group_ns and t_c[i] - t_c[i - 1] >= quiet_ns:
            starts.append(i)
    out: list[int] = []
    for a, b in zip(starts, [*starts[1:], cand.size], strict=True):
        if a >= cand.size:
            break
        members = cand[a:b]
        peak = float(steps[members].max())
        first = members[np.flatnonzero(steps[members] >= 0.5 * peak)[0]]
        out.append(int(t[first + 1]))
    return out


def coarse_release_ns(path: Path, accel: dict[str, SignalBlock],
                      strain: dict[str, SignalBlock]) -> int:
    """Where the release is in a recording with no release mark: the first bar-accelerometer
    step of at least half the largest (the knock dwarfs everything else of a mass-release
    test), else the first sample where the left-axle strain leaves its starting level by 8
    noise sigma (at least 1 % of the step) for 3 samples: a few ms after the release even
    for a slow first mode, inside the window :func:`refine_release` searches before it.

    Raises
    ------
    MeasurementError : neither is found.
    """
    acc = accel.get(ACCEL_MESSAGE)
    if acc is not None and acc.t_ns.size > 2:
        best: int | None = None
        for name in BAR_ACCEL_SIGNALS:
            v = acc.values.get(name)
            if v is None:
                continue
            d = np.abs(np.diff(v))
            d[~np.isfinite(d)] = 0.0
            peak = float(d.max(initial=0.0))
            if peak < KNOCK_MIN_STEP:  # no knock: see accel_onset_ns
                continue
            k = int(np.flatnonzero(d >= 0.5 * peak)[0]) + 1
            best = int(acc.t_ns[k]) if best is None else min(best, int(acc.t_ns[k]))
        if best is not None:
            return best
    blk = strain.get(STRAIN_MESSAGE)
    if blk is not None and blk.t_ns.size > 64 and STRAIN_SIGNAL_NAMES[0] in blk.values:
        t, v = blk.t_ns, blk.values[STRAIN_SIGNAL_NAMES[0]]
        n0 = max(32, min(t.size // 10, int(np.searchsorted(t, t[0] + round(BASELINE_S * 1e9)))))
        level = float(np.nanmedian(v[:n0]))
        sigma = _robust_sigma(np.diff(v[:n0])) / math.sqrt(2.0)
        dev = np.abs(v - level)
        thr = max(8.0 * sigma if math.isfinite(sigma) else 0.0,
                  0.01 * float(np.nanmax(dev[n0:], initial=0.0)))
        above = dev > thr
        run = above[:-2] & above[1:-1] & above[2:]
        idx = np.flatnonzero(run[n0:])
        if idx.size and thr > 0:
            return int(t[n0 + int(idx[0])])
    raise MeasurementError(
        f"{path}: no release found: no 'release' or 'trigger' event, no magnet edge, no "
        "bar-accelerometer knock and no strain step (map the rig's accelerometers or "
        "status in the rig file)")
