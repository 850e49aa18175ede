"""Measured against simulated: the metrics of one test (pure numerics, no I/O).

All signals are twists in rad on one time base ``t_s`` (n,), seconds from the release. Metrics:

NRMSE
    per channel and window ``W`` in ``windows_s`` (the paper's 1.0 s and 1.4 s): the RMS of
    measured minus simulated over the samples with ``0 <= t_s <= W``, divided by the **measured
    peak-to-peak in that window** (so 0 is a perfect match and 1 an error as large as the
    motion itself).

First mode per half cycle / per cycle (the paper's figure 19)
    the signal (default the left axle twist) is low-passed (zero-phase Butterworth well below
    the axle modes) and its alternating extrema after the release are located to sub-sample
    precision (parabola through the three samples about each). Half cycle ``k`` runs from
    extremum ``k`` to ``k+1``: frequency ``1 / (2 (t_{k+1} - t_k))``. The range of a half cycle
    is ``R_k = |x_{k+1} - x_k|``; one cycle later it has decayed by the logarithmic decrement
    ``delta = ln(R_k / R_{k+2})``, so the damping ratio of that cycle is
    ``delta / sqrt(4 pi^2 + delta^2)``. Ranges, unlike extrema, need no equilibrium level, and
    for a damped sinusoid both formulas are exact (damped frequency, true damping ratio).
    Extrema count only beyond a hysteresis of ``floor_fraction`` of the signal's range after the
    release (so noise and flat lash stretches make none). Half cycles that
    overlap a lash passage are flagged; ``mean_hz`` is over the others (the linear mode exists
    only while the lashes are closed; ``mean_hz_all`` includes them).

Axle modes
    each axle twist is band-passed around the model's axle mode (factor 2 either side) and, in
    the first window after the release with the lashes closed (:func:`closed_window`), its
    extrema give the
    frequency (mean half-period) and the damping (slope ``-sigma`` of ``ln|extremum|`` against
    time: ``zeta = sigma / sqrt(sigma^2 + omega_d^2)``). A fit outside the inner part of the
    band (:data:`AXLE_BAND_INNER`) or with a damping ratio outside (0, 0.5) is the filter
    ringing, not a mode, and is reported as NaN.

Lash passages (the paper's experiment III)
    while a clearance is in lash the shafts on one side of it carry (almost) no torque, so
    their strain goes flat at zero: the output-shaft strain for the parking pawl, both axle
    strains for the final drive. A stretch of at least ``min_flat_s`` where the
    median-filtered twist stays below ``zero_fraction`` of the channel's rest twist under the
    mean load (both axles for the final drive) is one passage: a ``separation`` at its start
    from the flank the twist came from (sign before it: +1 = the loaded flank) and a
    ``contact`` at its end on the flank it goes to. Stretches closer than ``merge_s``, or with
    the twist between them never beyond ``HYSTERESIS`` times the band, are one (a bounce, or
    noise at the band's edge): each counted crossing is a real one. ``durations_s`` are the
    flat stretches' lengths per element (they carry the lash size). Passages of the two
    clearances that overlap in time form one swing of the driveline; ``pattern`` lists the
    swings' kinds in order, runs collapsed (e.g. ``double-single``: double-sided impacts
    receding to single-sided ones).
    Note the strains cannot tell the pawl from the final drive when both (or only the final
    drive) are open: the output shaft then reads zero too; this follows the rule above. The
    simulated side is the solver's contact timeline with open intervals closer than
    ``merge_s`` merged and the remainder shorter than ``min_flat_s`` dropped (what the strain
    detector could resolve); ``count_raw`` keeps every solver crossing. ``count[element]`` is
    the number of crossings (separations plus contacts) of that element after the release.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.analysis.comparison import (
    AxleMode,
    ChannelFit,
    Comparison,
    CycleFit,
    DecayFit,
    FirstMode,
    LashComparison,
    LashPassages,
)
from twin.analysis.filters import medfilt
from twin.analysis.signals import _filled, _fs, bandpass, extrema, lowpass

FloatArray = NDArray[np.float64]

#: twist channels whose flat stretches show each clearance in lash
LASH_SIGNALS: dict[str, tuple[str, ...]] = {
    "parking_pawl": ("output_shaft",),
    "final_drive": ("axle_left", "axle_right"),
}
AXLE_MODES: dict[str, str] = {"axle_left": "axle left", "axle_right": "axle right"}
#: an axle-mode fit counts only inside this part of the (0.5x-2x) pass band
AXLE_BAND_INNER: tuple[float, float] = (0.65, 1.6)
#: a lash passage ends for good only when the twist leaves the near-zero band by this factor
HYSTERESIS = 2.0


@dataclass(frozen=True)
class CompareOptions:
    """Tuning of the metrics (defaults suit the rig at 2 kHz)."""

    windows_s: tuple[float, ...] = (1.0, 1.4)
    first_mode_signal: str = "axle_left"
    first_mode_lowpass_factor: float = 3.5  # cut-off = factor x model first mode
    floor_fraction: float = 0.005  # extremum hysteresis, of the range after the release
    axle_window_s: tuple[float, float] = (0.03, 0.4)
    axle_floor_fraction: float = 0.05
    zero_fraction: float = 0.12
    median_s: float = 0.005
    min_flat_s: float = 0.010
    merge_s: float = 0.010  # flat stretches (open intervals) closer than this are one
    side_s: float = 0.02  # flank of a crossing: mean twist over this long before/after


# -- NRMSE ------------------------------------------------------------------------------------


def nrmse(t_s: FloatArray, measured: FloatArray, simulated: FloatArray, window_s: float) -> float:
    """RMS(measured - simulated) / peak-to-peak(measured) over ``0 <= t_s <= window_s``.

    Shapes (n,); NaN samples are skipped; NaN when the window holds fewer than 2 samples or the
    measured signal is constant there.
    """
    sel = (t_s >= 0.0) & (t_s <= window_s) & np.isfinite(measured) & np.isfinite(simulated)
    if sel.sum() < 2:
        return math.nan
    m = measured[sel]
    p2p = float(m.max() - m.min())
    if not p2p > 0:
        return math.nan
    return float(np.sqrt(np.mean((m - simulated[sel]) ** 2)) / p2p)


# -- extrema and per-cycle analysis -----------------------------------------------------------


#: a half cycle whose range is below this fraction of a neighbour's is no swing of the mode
#: but a wiggle inside a lash stretch (issue 14: read as 4 Hz "cycles"); a decaying mode
#: loses far less per half cycle (exp(-pi zeta): 0.64 at 14 %)
FLAT_HALF_CYCLE_FRACTION = 0.2
#: a first mode outside this band about the model's is not the same mode (flagged invalid)
MODE_BAND: tuple[float, float] = (0.5, 2.0)


def per_cycle(t_s: FloatArray, x: FloatArray, *, lowpass_hz: float | None,
              t_min: float = 0.0, floor_fraction: float = 0.005,
              lash_intervals: Sequence[tuple[float, float]] = (),
              model_hz: float | None = None) -> dict[str, Any]:
    """First-mode frequency per half cycle and damping ratio per cycle (see module doc).

    Parameters
    ----------
    t_s, x : (n,) time (s from the release) and signal
    lowpass_hz : cut-off of the zero-phase low-pass applied first (None: no filter)
    lash_intervals : (start, end) of lash passages; half cycles overlapping them are flagged
    model_hz : the model's first mode; a mean outside :data:`MODE_BAND` times it is flagged

    Half cycles overlapping a lash passage, whose range is below
    :data:`FLAT_HALF_CYCLE_FRACTION` of a neighbour's (a wiggle inside a flat lash stretch) or
    whose frequency is outside :data:`MODE_BAND` times ``model_hz`` (``half_cycle_excluded``)
    are their own segments: left out of the means, as are the cycles whose ranges they give.
    ``invalid_reasons`` says why the means are no result: no half cycle left, no lash-free
    cycle, a negative damping ratio in a lash-free cycle.

    Returns
    -------
    dict with half_cycle_t_s, half_cycle_hz, half_cycle_in_lash, cycle_t_s,
    cycle_damping_ratio, cycle_in_lash, mean_hz (damped, lash-free half cycles), mean_hz_all,
    mean_damping_ratio (lash-free cycles), natural_hz (``mean_hz / sqrt(1 - zeta^2)``, the
    undamped frequency to set against a modal value; ``mean_hz`` when no lash-free cycle gives
    a damping ratio), extrema_t_s, extrema_value, half_cycle_excluded, invalid_reasons
    """
    y = lowpass(t_s, x, lowpass_hz) if lowpass_hz else _filled(x)
    after = (t_s >= t_min) & np.isfinite(x)
    h = floor_fraction * float(np.ptp(y[after])) if after.any() else 0.0
    te, ve = extrema(t_s, y, t_min, hysteresis=h)
    half_t = 0.5 * (te[1:] + te[:-1])
    half_hz = 0.5 / np.diff(te) if te.size > 1 else np.zeros(0)
    in_lash = np.array([any(a < te[k + 1] and b > te[k] for a, b in lash_intervals)
                        for k in range(max(te.size - 1, 0))], dtype=bool)
    ranges = np.abs(np.diff(ve))
    nb = np.maximum(np.concatenate(([0.0], ranges[:-1])), np.concatenate((ranges[1:], [0.0])))
    flat = ranges < FLAT_HALF_CYCLE_FRACTION * nb
    if model_hz is not None and math.isfinite(model_hz) and model_hz > 0:
        flat |= (half_hz < MODE_BAND[0] * model_hz) | (half_hz > MODE_BAND[1] * model_hz)
    out = in_lash | flat  # their own segments, not the linear mode
    cyc_t: list[float] = []
    cyc_z: list[float] = []
    cyc_lash: list[bool] = []
    for k in range(ranges.size - 2):
        delta = math.log(ranges[k] / ranges[k + 2])
        cyc_z.append(delta / math.sqrt(4 * math.pi**2 + delta**2))
        cyc_t.append(float(np.mean(te[k:k + 4])))
        cyc_lash.append(bool(out[k] or out[k + 2]))
    free = half_hz[~out]
    z_free = np.array([z for z, lash in zip(cyc_z, cyc_lash, strict=True) if not lash])
    mean_hz = float(np.mean(free)) if free.size else math.nan
    mean_z = float(np.mean(z_free)) if z_free.size else math.nan
    natural = (mean_hz / math.sqrt(1 - mean_z**2) if math.isfinite(mean_z) and 0 <= mean_z < 1
               else mean_hz)
    reasons: list[str] = []
    if not free.size:
        off = int(np.count_nonzero(flat))
        reasons.append("no lash-free half cycle in the mode's band: every swing passes "
                       f"through a lash or is off the model's mode ({off} of {half_hz.size} "
                       f"outside {MODE_BAND[0]:g}-{MODE_BAND[1]:g}x the model or flat)")
    if z_free.size and bool(np.any(z_free < 0)):
        reasons.append(f"negative damping ratio {float(z_free.min()):.2f} in a lash-free cycle")
    elif free.size and not z_free.size:
        reasons.append("no lash-free cycle for the damping ratio")
    return {
        "half_cycle_t_s": half_t.tolist(),
        "half_cycle_hz": half_hz.tolist(),
        "half_cycle_in_lash": in_lash.tolist(),
        "cycle_t_s": cyc_t,
        "cycle_damping_ratio": cyc_z,
        "cycle_in_lash": cyc_lash,
        "mean_hz": mean_hz,
        "mean_hz_all": float(np.mean(half_hz)) if half_hz.size else math.nan,
        "mean_damping_ratio": mean_z,
        "natural_hz": natural,
        "extrema_t_s": te.tolist(),
        "extrema_value": ve.tolist(),
        "half_cycle_excluded": flat.tolist(),
        "invalid_reasons": reasons,
    }


def decay_fit(t_s: FloatArray, x: FloatArray, window_s: tuple[float, float],
              floor_fraction: float = 0.05) -> dict[str, float]:
    """Frequency and damping ratio of an oscillation about zero from its extrema in a window.

    Returns {"hz", "damping_ratio", "extrema"}; NaN when fewer than 4 extrema are found.
    """
    sel = (t_s >= window_s[0]) & (t_s <= window_s[1]) & np.isfinite(x)
    h = floor_fraction * float(np.max(np.abs(x[sel]))) if sel.any() else 0.0
    te, ve = extrema(t_s, x, window_s[0], window_s[1], hysteresis=h)
    if ve.size < 4:
        return {"hz": math.nan, "damping_ratio": math.nan, "extrema": float(ve.size)}
    wd = math.pi / float(np.mean(np.diff(te)))
    slope = float(np.polyfit(te, np.log(np.abs(ve)), 1)[0])
    sigma = -slope
    return {"hz": wd / (2 * math.pi), "damping_ratio": sigma / math.hypot(sigma, wd),
            "extrema": float(ve.size)}


# -- lash passages ----------------------------------------------------------------------------


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, stop) index runs of True."""
    if not mask.any():
        return []
    m = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True))


def flat_stretches(t_s: FloatArray, signals: Sequence[FloatArray], rest: Sequence[float], *,
                   zero_fraction: float = 0.12, median_s: float = 0.005,
                   min_flat_s: float = 0.010, merge_s: float = 0.005) -> list[tuple[int, int]]:
    """Index runs [start, stop) where every signal is near zero (see module doc)."""
    fs = _fs(t_s)
    width = max(1, round(median_s * fs)) | 1
    near = np.ones(t_s.size, dtype=bool)
    # hysteresis: two stretches are separate passages only if the twist between them leaves
    # the band by a clear margin (HYSTERESIS x the band on some signal), else it is a bounce
    # or noise at the band's edge and they are one
    out_far = np.zeros(t_s.size, dtype=bool)
    for x, r in zip(signals, rest, strict=True):
        xf = medfilt(_filled(x), width)
        near &= np.abs(xf) < zero_fraction * abs(r)
        out_far |= np.abs(xf) > HYSTERESIS * zero_fraction * abs(r)
    runs = _runs(near)
    merged: list[tuple[int, int]] = []
    for a, b in runs:
        if merged and (t_s[a] - t_s[merged[-1][1] - 1] <= merge_s
                       or not out_far[merged[-1][1]:a].any()):
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    return [(a, b) for a, b in merged if t_s[b - 1] - t_s[a] >= min_flat_s]


def _side(x: FloatArray, idx: FloatArray | NDArray[np.int64]) -> int:
    v = x[idx]
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0
    return 1 if float(np.mean(v)) > 0 else -1  # the mean: impact ringing averages out


def lash_from_signals(t_s: FloatArray, twists: Mapping[str, FloatArray],
                      rest_rad: Mapping[str, float],
                      opts: CompareOptions = CompareOptions()) -> dict[str, Any]:
    """Lash passages found in the twists (flat near-zero stretches) after the release."""
    crossings: list[dict[str, Any]] = []
    intervals: dict[str, list[tuple[float, float]]] = {}
    fs = _fs(t_s)
    look = max(2, round(opts.side_s * fs))
    for element, chans in LASH_SIGNALS.items():
        if not all(c in twists for c in chans):
            continue
        sigs = [twists[c] for c in chans]
        runs = flat_stretches(t_s, sigs, [rest_rad[c] for c in chans],
                              zero_fraction=opts.zero_fraction, median_s=opts.median_s,
                              min_flat_s=opts.min_flat_s, merge_s=opts.merge_s)
        ref = np.sum([x / abs(rest_rad[c]) for x, c in zip(sigs, chans, strict=True)], axis=0)
        intervals[element] = []
        for j, (a, b) in enumerate(runs):
            if t_s[b - 1] < 0.0:
                continue
            intervals[element].append((float(t_s[a]), float(t_s[b - 1])))
            prev_end = runs[j - 1][1] if j > 0 else 0
            next_start = runs[j + 1][0] if j + 1 < len(runs) else t_s.size
            if t_s[a] >= 0.0 and a > 0:
                before = np.arange(max(prev_end, a - look), a)
                crossings.append({"t_s": float(t_s[a]), "element": element, "kind": "separation",
                                  "side": _side(ref, before)})
            if b < t_s.size:
                after = np.arange(b, min(next_start, b + look))
                crossings.append({"t_s": float(t_s[b - 1]), "element": element,
                                  "kind": "contact", "side": _side(ref, after)})
    return _lash_summary(crossings, intervals)


def lash_from_timeline(state_t_s: FloatArray, states: NDArray[np.int64],
                       clearance_names: Sequence[str], t_end_s: float,
                       opts: CompareOptions = CompareOptions(),
                       first_separation_of: Collection[str] | None = None) -> dict[str, Any]:
    """Lash passages of the simulated contact timeline after the release (see module doc).

    ``state_t_s`` (k,) in seconds from the release, ``states`` (k, n_clearance).
    ``first_separation_of``: the clearances whose separations count for
    ``first_separation_t_s`` (None: all).
    """
    crossings: list[dict[str, Any]] = []
    intervals: dict[str, list[tuple[float, float]]] = {}
    raw_count: dict[str, int] = {}
    st = np.asarray(states).reshape(len(state_t_s), len(clearance_names))
    for c, element in enumerate(clearance_names):
        col = st[:, c]
        opens: list[list[float]] = []  # [t_open, t_close, side_from, side_to]
        n_raw = 0
        for i in range(1, col.size):
            if col[i] == col[i - 1]:
                continue
            if state_t_s[i] >= 0.0:
                n_raw += 1
            if col[i] == 0 and col[i - 1] != 0:
                opens.append([float(state_t_s[i]), math.inf, float(col[i - 1]), 0.0])
            elif col[i] != 0 and col[i - 1] == 0:
                if opens and math.isinf(opens[-1][1]):
                    opens[-1][1], opens[-1][3] = float(state_t_s[i]), float(col[i])
                else:  # open from the start
                    opens.append([-math.inf, float(state_t_s[i]), 0.0, float(col[i])])
        if col.size and col[0] == 0 and not opens:
            opens.append([-math.inf, math.inf, 0.0, 0.0])
        merged: list[list[float]] = []
        for o in opens:
            if merged and o[0] - merged[-1][1] <= opts.merge_s:
                merged[-1][1], merged[-1][3] = o[1], o[3]
            else:
                merged.append(list(o))
        raw_count[element] = n_raw
        intervals[element] = []
        for a, b, s_from, s_to in merged:
            if min(b, t_end_s) - a < opts.min_flat_s or b < 0.0:
                continue
            intervals[element].append((a, min(b, t_end_s)))
            if a >= 0.0:
                crossings.append({"t_s": a, "element": element, "kind": "separation",
                                  "side": int(s_from)})
            if b <= t_end_s:
                crossings.append({"t_s": b, "element": element, "kind": "contact",
                                  "side": int(s_to)})
    out = _lash_summary(crossings, intervals, first_separation_of)
    out["count_raw"] = raw_count
    return out


def _lash_summary(crossings: list[dict[str, Any]],
                  intervals: Mapping[str, list[tuple[float, float]]],
                  first_separation_of: Collection[str] | None = None) -> dict[str, Any]:
    crossings.sort(key=lambda c: c["t_s"])
    count = {e: sum(1 for c in crossings if c["element"] == e) for e in intervals}
    seps = [c["t_s"] for c in crossings if c["kind"] == "separation"
            and (first_separation_of is None or c["element"] in first_separation_of)]
    # a passage is double-sided when it leaves one flank and closes on the other
    passages: list[tuple[float, float, bool]] = []
    by_element: dict[str, str] = {}
    for e in intervals:
        ce = [c for c in crossings if c["element"] == e]
        mine = [(s["t_s"], k["t_s"], s["side"] != k["side"]) for s, k in itertools.pairwise(ce)
                if s["kind"] == "separation" and k["kind"] == "contact"]
        by_element[e] = _pattern([d for _, _, d in mine])
        passages += mine
    # passages of different clearances that overlap in time are one swing of the driveline
    swings: list[list[Any]] = []
    for a, b, d in sorted(passages):
        if swings and a <= swings[-1][1]:
            swings[-1][1] = max(swings[-1][1], b)
            swings[-1][2] = swings[-1][2] or d
        else:
            swings.append([a, b, d])
    double = any(c["side"] == -1 for c in crossings) or any(d for _, _, d in passages)
    return {
        "crossings": crossings,
        "count": count,
        "first_separation_t_s": min(seps) if seps else None,
        "double_sided": bool(double),
        "pattern": _pattern([bool(sw[2]) for sw in swings]),
        "pattern_by_element": by_element,
        "swings_s": [[float(sw[0]), float(sw[1]), "double" if sw[2] else "single"]
                     for sw in swings],
        "last_double_sided_t_s": max((float(sw[0]) for sw in swings if sw[2]), default=None),
        "intervals_s": {e: [list(iv) for iv in ivs] for e, ivs in intervals.items()},
        "durations_s": {e: [float(b - a) for a, b in ivs] for e, ivs in intervals.items()},
    }


def _pattern(doubles: Sequence[bool]) -> str:
    """Sequence of passage kinds, runs collapsed: e.g. ``double-single``; ``none`` if empty."""
    out: list[str] = []
    for d in doubles:
        name = "double" if d else "single"
        if not out or out[-1] != name:
            out.append(name)
    return "-".join(out) if out else "none"


# -- all together -----------------------------------------------------------------------------


def compare(
    t_s: FloatArray,
    measured_rad: Mapping[str, FloatArray],
    simulated_rad: Mapping[str, FloatArray],
    *,
    rest_rad: Mapping[str, float],
    model_first_mode_hz: float,
    model_axle_mode_hz: Mapping[str, float],
    sim_state_t_s: FloatArray,
    sim_states: NDArray[np.int64],
    clearance_names: Sequence[str],
    options: CompareOptions = CompareOptions(),
) -> Comparison:
    """All metrics of one test.

    Parameters
    ----------
    t_s : (n,) seconds from the release (measured STRAIN times)
    measured_rad, simulated_rad : channel -> (n,) twist; simulated NaN where not simulated
    rest_rad : channel -> model static twist under the mean load (after the release)
    model_first_mode_hz : the model's first (shuffle) mode with the lashes closed
    model_axle_mode_hz : channel -> model axle-mode frequency (``axle_left``, ``axle_right``)
    sim_state_t_s, sim_states : simulated contact timeline, (k,) s from the release, (k, n_c)
    clearance_names : names of the clearances (columns of ``sim_states``)
    """
    o = options
    t = np.asarray(t_s, dtype=float)
    channels = {
        ch: {"nrmse": {_wkey(w): nrmse(t, measured_rad[ch], simulated_rad[ch], w)
                       for w in o.windows_s}}
        for ch in measured_rad if ch in simulated_rad
    }
    after = t >= 0
    t_end = float(t[-1])
    lash_meas = lash_from_signals(t, measured_rad, rest_rad, o)
    # like with like: the measured side sees the pawl and the final drive only (a spline of
    # the twin separates first and silently, inside the gauged axle's load path)
    seen = LASH_SIGNALS if any(e in LASH_SIGNALS for e in clearance_names) else None
    lash_sim = lash_from_timeline(np.asarray(sim_state_t_s, dtype=float), sim_states,
                                  clearance_names, t_end, o, first_separation_of=seen)
    sim_sel = after & np.all([np.isfinite(simulated_rad[c]) for c in simulated_rad], axis=0)
    lash_sim_sig = lash_from_signals(t, {c: np.where(sim_sel, v, np.nan)
                                         for c, v in simulated_rad.items()}, rest_rad, o)
    sig = o.first_mode_signal
    cut = o.first_mode_lowpass_factor * model_first_mode_hz
    fm_meas = per_cycle(t, measured_rad[sig], lowpass_hz=cut, t_min=0.0,
                        floor_fraction=o.floor_fraction,
                        lash_intervals=_all_intervals(lash_meas), model_hz=model_first_mode_hz)
    fm_sim = per_cycle(t, simulated_rad[sig], lowpass_hz=cut, t_min=0.0,
                       floor_fraction=o.floor_fraction,
                       lash_intervals=_all_intervals(lash_sim), model_hz=model_first_mode_hz)
    axle: dict[str, Any] = {}
    for ch, f_model in model_axle_mode_hz.items():
        if ch not in measured_rad or ch not in simulated_rad:
            continue
        out: dict[str, Any] = {"model_hz": f_model}
        for label, x, lash in (("measured", measured_rad[ch], lash_meas),
                               ("simulated", simulated_rad[ch], lash_sim)):
            win = closed_window(_all_intervals(lash), o.axle_window_s, t_end)
            xb = bandpass(t, x, 0.5 * f_model, 2.0 * f_model)
            fit: dict[str, Any] = dict(decay_fit(t, xb, win, o.axle_floor_fraction))
            if not (AXLE_BAND_INNER[0] * f_model <= fit["hz"] <= AXLE_BAND_INNER[1] * f_model
                    and 0.0 < fit["damping_ratio"] < 0.5):
                # a band-pass always rings at something; near its edges that is the filter,
                # not a mode
                fit.update(hz=math.nan, damping_ratio=math.nan, note="no mode in the band")
            fit["window_s"] = list(win)
            out[label] = fit
        axle[ch] = out
    return Comparison(
        windows_s=tuple(o.windows_s),
        channels={ch: ChannelFit(c["nrmse"]) for ch, c in channels.items()},
        first_mode=FirstMode(model_first_mode_hz, sig, cut, CycleFit.from_dict(fm_meas),
                             CycleFit.from_dict(fm_sim)),
        axle_mode={ch: AxleMode(a["model_hz"], DecayFit.from_dict(a["measured"]),
                                DecayFit.from_dict(a["simulated"])) for ch, a in axle.items()},
        lash=LashComparison(
            LashPassages.from_dict(lash_meas), LashPassages.from_dict(lash_sim),
            LashPassages.from_dict(lash_sim_sig),
            "pawl: output-shaft twist flat at zero; final drive: both axle twists"),
    )


def closed_window(lash_intervals: Sequence[tuple[float, float]], window_s: tuple[float, float],
                  t_end: float, settle_s: float = 0.02,
                  min_s: float = 0.1) -> tuple[float, float]:
    """First stretch with every lash closed, as long as ``window_s`` at most: from
    ``window_s[0]`` (or ``settle_s`` after a lash passage covering it) to the next passage.
    Stretches shorter than ``min_s`` are skipped; the last resort is ``window_s`` itself."""
    ivs = sorted(lash_intervals)
    length = window_s[1] - window_s[0]
    start = window_s[0]
    while start < t_end:
        covering = [b for a, b in ivs if a <= start <= b]
        if covering:
            start = max(covering) + settle_s
            continue
        nxt = min((a for a, _ in ivs if a > start), default=math.inf)
        end = min(start + length, nxt, t_end)
        if end - start >= min_s:
            return (start, end)
        start = nxt
    return window_s


def _wkey(w: float) -> str:
    return f"{w:.1f}"


def _all_intervals(lash: Mapping[str, Any]) -> list[tuple[float, float]]:
    return [(float(iv[0]), float(iv[1])) for ivs in lash["intervals_s"].values() for iv in ivs]
