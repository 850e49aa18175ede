"""Identify rig parameters from recorded tests: :func:`identify` -> :class:`IdentifyResult`.

The cost. For every recording and twist channel, the bridge output ``m(t)`` (mV) over the
window (default 0-4 s after the release, plus 0.2 s of the static level before it; a rocking
test's from its hands-off on, the twin's state there set up once from the free response and
then fitted with the model as the ``state.*`` values, :mod:`twin.identify.rocking`) is
compared with ``G * theta_sim(t)``: the twin's
twist from the exact solver (:func:`twin.solvers.integrate.solve`, the default backend) on a
coarse grid (one recorded sample per ``grid_dt_s``, default 5 ms: 12 per axle-mode cycle; the
solver is exact at any sample, so this loses only data: on the bench the identified values
agree with a 2 ms grid to 0.1 % at a third of the time per solve). The reported NRMSE are on
the same grid.
The bridge offset of each recording and channel is eliminated (the mean of the difference: the
static level), the residual divided by ``G`` times the measured peak-to-peak twist so every
channel weighs as in an NRMSE. The gain ``G`` is a free parameter (group ``gains``, one per
channel shared by all recordings); otherwise the rig file's known gauge gain or the load-step
gain with the current model (model-dependent, as replay's calibration).

The fit. ``scipy.optimize.least_squares`` (trf) in scaled coordinates: log(value) for the
positive parameters, within bounds. The Jacobian is by forward differences (one solve per model
parameter and recording; gain columns reuse the cached simulation). It runs in stages:

1. Friction makes the cost non-convex (a stuck twin has no gradient in the torque) and trades
   against the first mode's viscous damping (the shipped value is a viscous-only fit): for each
   damping multiple (:data:`DAMPING_STARTS`) the best friction start (:data:`FRICTION_STARTS`)
   is fitted briefly on friction and damping alone; the lowest cost goes on.
2. Every free value but the lashes.
3. A lash enters the twist only once the twin reaches the clearance's far flank (the flank
   position is its reference otherwise): with the stage-2 values each lash whose far flank is
   reached is kept, the others refused. The kept ones are scanned (:data:`LASH_STARTS`: the
   cost is piecewise smooth in a lash, kinked where a crossing appears; on the full grid up to
   :data:`FULL_SCAN_LASHES`, one at a time beyond), refined one at a time on finer grids
   (:data:`LASH_REFINE`: least squares does not leave a kink), then everything is fitted
   together.

Standard errors from ``(J^T J)^-1 s^2`` with ``s^2 = SSR / (n - p)``: the residuals are
correlated in time (colored noise and model error), so they are lower bounds. Parameters with
``|corr| > 0.95`` are named in ``warnings``; a group no recording informs
(:data:`twin.identify.params.INFORMED_BY`, e.g. lashes from experiment I only) is refused (held
at its start value, with a warning). Free gains come with a warning that they take their
scale from the file's inertias (:data:`twin.identify.params.GAIN_SCALE_WARNING`; the bench
recovers the axle gains to 0.1 % with the rig's inertias known). With ``accel_weight`` the
bar accelerometers join the cost (absolute units, see :mod:`twin.identify.simulate`).
"""

from __future__ import annotations

import itertools
import math
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from twin.analysis.measured import MeasuredTest
from twin.analysis.metrics import per_cycle
from twin.analysis.replay import TwinSetup, twin_setup
from twin.analysis.rigfile import GaugeCalibration
from twin.analysis.testrun import TWIST_CHANNELS
from twin.identify.combined import combined_values, split_warnings
from twin.identify.params import (
    FRICTION_KEY,
    GAIN_SCALE_WARNING,
    INFORMED_BY,
    STATE_BOUND,
    STATE_GROUP,
    FreeParameter,
    IdentifyError,
    expand,
    file_value,
    group_of,
    lash_clearance,
    split_held,
    state_name,
    with_values,
    write_params,
)
from twin.identify.results import (
    ChannelFit,
    CycleCompare,
    FittedValue,
    IdentifyResult,
    Trace,
)
from twin.identify.rocking import rocking_anchor, rocking_twin
from twin.identify.simulate import FitData, Sim, Simulations, fit_data
from twin.model.paramfile import read_toml

FloatArray = NDArray[np.float64]

FRICTION_STARTS = (0.25, 0.5, 1.0, 2.0, 4.0)  # multiples of the start torque scanned first
# scanned with the friction: multiples of the first mode's viscous damping (the friction takes
# over a share of it; the shipped file's value is the viscous-only fit)
DAMPING_STARTS = (1.0, 0.5, 0.25)
FIRST_MODE_DAMPING = "damping.tyre_inertial_each_nms_per_rad"
DISSIPATION_NFEV = 4  # evaluations of each brief friction + damping fit from a scanned start
LASH_STARTS = (0.6, 0.8, 1.0, 1.25, 1.6)  # multiples of each lash scanned once it matters
FULL_SCAN_LASHES = 2  # up to this many lashes scanned on the full grid, more one at a time
LASH_REFINE = ((0.9, 0.95, 1.05, 1.1), (0.97, 0.985, 1.015, 1.03))  # then around the best
CORR_LIMIT = 0.95
NO_INFORMATION = 1e-9  # a Jacobian column this small against the largest: no information
FD_STEP = 1e-3  # forward-difference step in the scaled coordinate (0.1 % of a log value)
REPORT_WINDOWS_S = ((0.0, 1.0), (1.0, 4.0), (0.0, 4.0))
CYCLE_LOWPASS_HZ = 5.0  # the first mode (1.4 Hz) without the 17 Hz axle ripple
DEFAULT_BOUNDS = (0.2, 5.0)  # multiples of the start value


def _fd_jacobian(fun: Callable[[FloatArray], FloatArray], u: FloatArray, hi: FloatArray
                 ) -> FloatArray:
    """Forward differences (backward at the upper bound) of ``fun`` in the scaled coordinates."""
    r0 = fun(u)
    cols = []
    for k in range(u.size):
        du = np.array(u, dtype=float)
        h = FD_STEP if du[k] + FD_STEP <= hi[k] else -FD_STEP
        du[k] += h
        cols.append((fun(du) - r0) / h)
    return np.column_stack(cols)


def _fit_subset(fun: Callable[[FloatArray], FloatArray], u: FloatArray, idx: Sequence[int],
                lo: FloatArray, hi: FloatArray, max_nfev: int) -> FloatArray:
    """``least_squares`` on the coordinates ``idx`` of ``u``, the others held."""
    if not idx:
        return u
    ix = np.asarray(idx)

    def sub(us: FloatArray) -> FloatArray:
        w = np.array(u, dtype=float)
        w[ix] = us
        return fun(w)

    sol = least_squares(sub, u[ix], jac=lambda us: _fd_jacobian(sub, us, hi[ix]),
                        bounds=(lo[ix], hi[ix]), method="trf", x_scale=1.0, max_nfev=max_nfev,
                        xtol=1e-6, ftol=1e-8)
    out = np.array(u, dtype=float)
    out[ix] = sol.x
    return out


def _best_start(fun: Callable[[FloatArray], FloatArray], u: FloatArray,
                grid: Sequence[dict[int, float]], lo: FloatArray, hi: FloatArray) -> FloatArray:
    """The lowest-cost point of ``grid`` (coordinate -> offset in the scaled coordinate from
    ``u``, clipped to the bounds), ``u`` itself included."""
    best, best_cost = u, float(0.5 * fun(u) @ fun(u))
    for offsets in grid:
        w = np.array(u, dtype=float)
        for k, du in offsets.items():
            w[k] = np.clip(u[k] + du, lo[k], hi[k])
        r = fun(w)
        if 0.5 * r @ r < best_cost:
            best, best_cost = w, float(0.5 * r @ r)
    return best


def _staged_fit(fun: Callable[[FloatArray], FloatArray], model: Simulations,
                params: Sequence[FreeParameter], u0: FloatArray, lo: FloatArray, hi: FloatArray,
                max_nfev: int) -> tuple[FloatArray, set[str], list[str]]:
    """The fit in stages (see the module doc): the scanned friction and damping start, every
    value but the lashes, then the lashes the twin now reaches the far flank of (scanned, then
    all together). Returns the scaled values, the lash parameters fitted and the refusals."""
    lash = [k for k, p in enumerate(params) if lash_clearance(p.name) is not None]
    base = [k for k in range(len(params)) if k not in lash]
    u = np.array(u0, dtype=float)
    k_fr = next((k for k, p in enumerate(params) if p.name == FRICTION_KEY), None)
    if k_fr is not None:  # non-convex in the friction torque: scan it with the viscous damping
        damp = [k for k in base if params[k].name == FIRST_MODE_DAMPING]
        # the start cost does not rank the basins well: the best friction start per damping
        # multiple, each fitted briefly with the dissipation alone, the lowest cost goes on
        dissipation = [k for k in base if k == k_fr or params[k].group == "damping"]
        tried = []
        for c in (DAMPING_STARTS if damp else (1.0,)):
            grid = [{k_fr: math.log(f), **{k: math.log(c) for k in damp}}
                    for f in FRICTION_STARTS]
            w = _fit_subset(fun, _best_start(fun, u, grid, lo, hi), dissipation, lo, hi,
                            DISSIPATION_NFEV)
            tried.append((float(0.5 * fun(w) @ fun(w)), w))
        u = min(tried, key=lambda cw: cw[0])[1]
    u = _fit_subset(fun, u, base, lo, hi, max_nfev)
    if not lash:
        return u, set(), []
    far = model.far_flanks({p.name: p.from_u(float(x)) for p, x in zip(params, u, strict=True)})
    kept, warnings = [], []
    for k in lash:
        clearance = lash_clearance(params[k].name)
        if clearance in far:
            kept.append(k)
            continue
        stage = "the start values" if not base else "the values fitted without the lashes"
        warnings.append(f"{params[k].name}: refused (held at {params[k].start:g}): with "
                        f"{stage} the twin never reaches the far flank of {clearance} in these "
                        "tests, so its lash size does not change the twist (a test that "
                        "crosses it is needed)")
    if kept:  # the cost is piecewise smooth in a lash (a kink where a crossing appears): scan
        if len(kept) <= FULL_SCAN_LASHES:
            grid = [dict(zip(kept, (math.log(f) for f in combo), strict=True))
                    for combo in itertools.product(LASH_STARTS, repeat=len(kept))]
            u = _best_start(fun, u, grid, lo, hi)
        else:  # the full grid grows as 5^n set-ups: one lash at a time, each from the last best
            for k in kept:
                u = _best_start(fun, u, [{k: math.log(f)} for f in LASH_STARTS if f != 1.0],
                                lo, hi)
        # the kinks stop least squares at the grid point it starts from (the lashes came out
        # at exactly 0.8 and 1.0 times their starts): refine one lash at a time on finer grids
        for factors in LASH_REFINE:
            for k in kept:
                u = _best_start(fun, u, [{k: math.log(f)} for f in factors], lo, hi)
        u = _fit_subset(fun, u, base + kept, lo, hi, max_nfev)
    return u, {params[k].name for k in kept}, warnings


def _scale(d: FitData, ch: str, gain: float) -> float:
    p2p = float(np.ptp(d.mv[ch][d.in_window])) / abs(gain)
    return abs(gain) * p2p if p2p > 0 else 1.0


def _residuals(data: Sequence[FitData], sims: list[Sim], values: dict[str, float],
               accel_weight: float = 0.0) -> FloatArray:
    parts = []
    for d, (twist, cal) in zip(data, sims, strict=True):
        for ch in TWIST_CHANNELS:
            g = values.get("gain." + ch, cal[ch])
            diff = d.mv[ch] - g * twist[ch]
            parts.append((diff - diff.mean()) / _scale(d, ch, cal[ch]))
        if accel_weight > 0:  # absolute units: no gain; offsets eliminated as for the bridges
            for sig, meas in d.accel.items():
                m = meas[d.accel_ok]
                diff = m - twist[sig][d.accel_ok]
                p2p = float(np.ptp(m)) if m.size > 1 else 0.0
                parts.append(accel_weight * (diff - diff.mean()) / (p2p if p2p > 0 else 1.0))
    return np.concatenate(parts)


def cost(data: Sequence[FitData], sims: list[Sim], values: dict[str, float],
         accel_weight: float = 0.0) -> float:
    """The fit's cost (half the sum of squared scaled residuals) of ``sims`` of ``data``."""
    r = _residuals(data, sims, values, accel_weight)
    return float(0.5 * r @ r)


def _nrmse(d: FitData, twist: dict[str, FloatArray], gains: dict[str, float],
           window_s: tuple[float, float]) -> dict[str, float]:
    out = {}
    for ch in TWIST_CHANNELS:
        g = gains[ch]
        diff = d.mv[ch] - g * twist[ch]
        meas = (d.mv[ch] - diff.mean()) / g  # calibrated twist (offset from the static level)
        sel = (d.t_s >= window_s[0]) & (d.t_s <= window_s[1])
        p2p = float(np.ptp(meas[sel])) if sel.sum() > 1 else 0.0
        out[ch] = (float(np.sqrt(np.mean((meas[sel] - twist[ch][sel]) ** 2)) / p2p)
                   if p2p > 0 else math.nan)
    return out


def _calibrated(d: FitData, twist: dict[str, FloatArray], gains: dict[str, float]
                ) -> dict[str, FloatArray]:
    out = {}
    for ch in TWIST_CHANNELS:
        diff = d.mv[ch] - gains[ch] * twist[ch]
        out[ch] = (d.mv[ch] - diff.mean()) / gains[ch]
    return out


def _cycles(d: FitData, twist: dict[str, FloatArray], gain: float) -> CycleCompare:
    diff = d.mv["axle_left"] - gain * twist["axle_left"]
    meas = (d.mv["axle_left"] - diff.mean()) / gain
    sel = d.in_window
    m = per_cycle(d.t_s[sel], meas[sel], lowpass_hz=CYCLE_LOWPASS_HZ)
    s = per_cycle(d.t_s[sel], twist["axle_left"][sel], lowpass_hz=CYCLE_LOWPASS_HZ)
    return CycleCompare(d.measured.source, float(m["mean_hz"]), float(s["mean_hz"]),
                        tuple(m["cycle_damping_ratio"][:3]), tuple(s["cycle_damping_ratio"][:3]))


def separate_advice(a: str, b: str) -> str:
    """What separates two values the data cannot: one of them held at a value known from
    elsewhere (``--set``), the kind of measurement named where it is standard."""
    gain, other = (a, b) if a.startswith("gain.") else (b, a)
    if gain.startswith("gain.") and other == f"stiffness.{gain[5:]}_nm_per_rad":
        # a dead-weight load fixes only gain / stiffness, as the static level already does
        return (f"hold one at a known value: --set {other}=... (the shaft's torsional "
                f"stiffness G J / L, from its geometry or a torsion test) or --set {gain}=... "
                "(mV/rad: a shunt calibration times the shaft's shear strain per radian of "
                "twist, r / L)")
    return f"hold one at a value known from elsewhere (--set {a}=... or --set {b}=...)"


def free_parameters(names: Sequence[str], doc: dict[str, Any], source: str,
                    gains0: dict[str, float]) -> list[FreeParameter]:
    out = []
    for name in expand(list(names), doc):
        if name.startswith("gain."):
            ch = name.split(".", 1)[1]
            if ch not in TWIST_CHANNELS:
                raise IdentifyError(f"--free {name}: no twist channel {ch!r}")
            g = gains0[ch]
            out.append(FreeParameter(name, "gains", g, min(0.5 * g, 2 * g), max(0.5 * g, 2 * g),
                                     log=g > 0))
            continue
        v = file_value(doc, name, source)
        if name == FRICTION_KEY:
            v = v if v > 0 else 1.0
            out.append(FreeParameter(name, group_of(name), v, 1e-3, 100.0))
        elif v > 0:
            out.append(FreeParameter(name, group_of(name), v, v * DEFAULT_BOUNDS[0],
                                     v * DEFAULT_BOUNDS[1]))
        else:
            raise IdentifyError(f"--free {name}: start value {v} in {source} is not positive")
    return out


def identify(recordings: Sequence[MeasuredTest], start_params: Path, free: Sequence[str], *,
             window_s: tuple[float, float] = (0.0, 4.0), hold_out: Sequence[MeasuredTest] = (),
             gauges: dict[str, GaugeCalibration] | None = None, grid_dt_s: float = 0.005,
             max_nfev: int = 30, progress: Callable[[int], None] | None = None,
             accel_weight: float = 0.0, held: Mapping[str, float] | None = None
             ) -> IdentifyResult:
    """Fit ``free`` parameters (groups or names, :data:`twin.identify.params.GROUPS`) of the rig
    parameter file ``start_params`` to ``recordings`` (see the module doc).

    ``held``: values known from elsewhere, set before the fit and held through it (file keys,
    or ``gain.<channel>`` as a known gauge calibration; :func:`~twin.identify.params.split_held`).

    ``accel_weight``: weight of each bar accelerometer in the cost against a bridge channel's
    (0: not used; see :mod:`twin.identify.simulate`).
    ``progress`` is called with 1 per solve. Raises :class:`IdentifyError`.
    """
    wall0 = time.perf_counter()
    if not recordings:
        raise IdentifyError("no recordings to identify from")
    if not 0 <= window_s[0] < window_s[1]:
        raise IdentifyError(f"--window {window_s[0]:g}:{window_s[1]:g}: need 0 <= start < end")
    if not (math.isfinite(accel_weight) and accel_weight >= 0):
        raise IdentifyError(f"--accel-weight {accel_weight:g}: must be >= 0")
    exps0 = {m.experiment for m in recordings}
    uninformed = []  # before any (costly) twin set-up: nothing any recording informs
    for name in expand(list(free)):
        exps, why = INFORMED_BY.get(group_of(name), ((), ""))
        if not exps or exps0 & set(exps):
            break
        uninformed.append(f"{name}: refused: no recording of {' or '.join(exps)} ({why})")
    else:
        raise IdentifyError("--free: nothing left to fit (" + "; ".join(uninformed) + ")")
    doc, held_gains = split_held(read_toml(start_params), dict(held or {}), list(free),
                                 str(start_params))
    if held_gains:
        gauges = {**(gauges or {}), **{
            ch: (replace(gauges[ch], gain_mv_per_rad=g, source="--set") if gauges and ch in gauges
                 else GaugeCalibration(ch, g, None, "--set")) for ch, g in held_gains.items()}}
    if not held:
        return _identify(recordings, start_params, doc, free, window_s, hold_out, gauges,
                         grid_dt_s, max_nfev, progress, accel_weight, wall0)
    with tempfile.TemporaryDirectory(prefix="rigtwin-held-") as tmp:
        # the set-ups read a file: the start with the held values
        start = write_params(Path(tmp) / "start.toml", doc)
        result = _identify(recordings, start, doc, free, window_s, hold_out, gauges,
                           grid_dt_s, max_nfev, progress, accel_weight, wall0)
    return replace(result, held=tuple((k, float(v)) for k, v in held.items()))


def _identify(recordings: Sequence[MeasuredTest], start_params: Path, doc: dict[str, Any],
              free: Sequence[str], window_s: tuple[float, float],
              hold_out: Sequence[MeasuredTest], gauges: dict[str, GaugeCalibration] | None,
              grid_dt_s: float, max_nfev: int, progress: Callable[[int], None] | None,
              accel_weight: float, wall0: float) -> IdentifyResult:
    """:func:`identify` once the held values are in ``doc`` (read from ``start_params``);
    ``wall0`` is when the call began (the result's ``wall_s`` counts from there)."""
    data: list[FitData] = []
    held: list[FitData] = []
    gains0: dict[str, list[float]] = {ch: [] for ch in TWIST_CHANNELS}
    rocking: dict[int, TwinSetup] = {}  # index in data -> its twin at the start values
    for group, recs in ((data, recordings), (held, hold_out)):
        for m in recs:
            ts = (rocking_twin(m, start_params, gauges) if m.experiment == "rocking"
                  else twin_setup(m, params_path=start_params, gauges=gauges))
            if group is data and m.experiment == "rocking":
                rocking[len(data)] = ts
            group.append(fit_data(m, window_s, grid_dt_s, ts.sensor_map,
                                  with_accel=group is data and accel_weight > 0))
            if group is data:
                for ch in TWIST_CHANNELS:
                    gains0[ch].append(ts.sensor_map.calibration(ch).gain_mv_per_rad)
    experiments = {d.measured.experiment for d in data}
    params = free_parameters(free, doc, str(start_params),
                             {ch: float(np.mean(v)) for ch, v in gains0.items()})
    warnings: list[str] = []
    refused: list[str] = []
    for p in list(params):
        exps, why = INFORMED_BY.get(p.group, ((), ""))
        if exps and not experiments & set(exps):
            refused.append(p.name)
            params.remove(p)
            warnings.append(f"{p.name}: refused (held at {p.start:g}): no recording of "
                            f"{' or '.join(exps)} ({why})")
    if not params:
        raise IdentifyError("--free: nothing left to fit (" + "; ".join(warnings) + ")")
    # a rocking test's state at the hands-off is fitted with the model (module doc)
    anchors = {i: rocking_anchor(data[i].measured, ts) for i, ts in rocking.items()}
    params += [FreeParameter(state_name(i, j), STATE_GROUP, 0.0, -STATE_BOUND, STATE_BOUND,
                             log=False)
               for i, a in anchors.items() for j in range(a.n_state)]
    model = Simulations(doc, data, window_s, gauges, progress, anchors)
    lo_all = np.array([p.to_u(p.lower) for p in params])
    hi_all = np.array([p.to_u(p.upper) for p in params])

    def values_of(ps: Sequence[FreeParameter], u: FloatArray) -> dict[str, float]:
        return {p.name: p.from_u(float(x)) for p, x in zip(ps, u, strict=True)}

    all_params = list(params)

    def fun(u: FloatArray) -> FloatArray:
        v = values_of(all_params, u)
        return _residuals(data, model.run(v), v, accel_weight)

    try:
        u0 = np.array([p.to_u(p.start) for p in params])
        r_start = fun(u0)
        cost_before = float(0.5 * r_start @ r_start)
        u, kept_lashes, lash_warnings = _staged_fit(fun, model, all_params, u0, lo_all, hi_all,
                                                     max_nfev)
        warnings += lash_warnings
        keep = [k for k, p in enumerate(all_params)
                if lash_clearance(p.name) is None or p.name in kept_lashes]
        refused += [p.name for p in all_params if lash_clearance(p.name) is not None
                    and p.name not in kept_lashes]
        if not keep:
            raise IdentifyError("--free: nothing left to fit (" + "; ".join(warnings) + ")")
        params = [all_params[k] for k in keep]
        lo, hi = lo_all[keep], hi_all[keep]
        u_hat = np.asarray(u[keep], dtype=float)

        def fun_kept(uk: FloatArray) -> FloatArray:
            v = values_of(params, uk)
            return _residuals(data, model.run(v), v, accel_weight)

        r_hat = fun_kept(u_hat)
        jm = _fd_jacobian(fun_kept, u_hat, hi)
        n, p_n = r_hat.size, u_hat.size
        s2 = float(r_hat @ r_hat) / max(n - p_n, 1)
        norms = np.linalg.norm(jm, axis=0)
        blind = norms <= NO_INFORMATION * max(float(norms.max()), 1e-300)
        for kb in np.flatnonzero(blind):  # the cost does not move with it: no information
            warnings.append(f"{params[kb].name}: the recordings carry no information on it "
                            "(the twin's response does not change with it); left at "
                            f"{params[kb].from_u(float(u_hat[kb])):.6g}, no standard error")
        cov = np.full((p_n, p_n), np.nan)
        informed = np.flatnonzero(~blind)
        jk = jm[:, informed]
        cov[np.ix_(informed, informed)] = np.linalg.pinv(jk.T @ jk) * s2
        sd = np.sqrt(np.clip(np.nan_to_num(np.diag(cov), nan=np.inf), 0.0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(sd, sd)
        corr = np.where(np.isfinite(corr), corr, 0.0)
        np.fill_diagonal(corr, 1.0)
        for i in range(p_n):
            for j in range(i + 1, p_n):
                if params[i].group == params[j].group == STATE_GROUP:
                    continue  # the state's modal amplitudes among themselves: no parameter
                if abs(corr[i, j]) > CORR_LIMIT:
                    warnings.append(f"{params[i].name} and {params[j].name}: correlation "
                                    f"{corr[i, j]:+.3f}; the data cannot separate them: "
                                    + separate_advice(params[i].name, params[j].name))
        if any(p.is_gain for p in params):
            warnings.append(GAIN_SCALE_WARNING)
        v_hat = values_of(params, u_hat)
        for k, p in enumerate(params):
            if not lo[k] + 1e-6 < u_hat[k] < hi[k] - 1e-6:
                warnings.append(f"{p.name} = {v_hat[p.name]:.6g} is at its bound "
                                f"[{p.lower:.4g}, {p.upper:.4g}]")
        names = [d.measured.source for d in data]
        fitted = tuple(
            FittedValue(p.name, p.group, p.start, v_hat[p.name],
                        float(v_hat[p.name] * sd[k]) if p.log else float(sd[k]),
                        tuple(n_ for n_, d in zip(names, data, strict=True)
                              if d.measured.experiment in INFORMED_BY.get(p.group, ((), ""))[0]))
            for k, p in enumerate(params))
        start_v = values_of(params, np.array([p.to_u(p.start) for p in params]))
        fits: list[ChannelFit] = []
        cycles: list[CycleCompare] = []
        traces: list[Trace] = []
        for group, is_held in ((data, False), (held, True)):
            if not group:
                continue
            sims0 = model.run(start_v, group, doc) if is_held else model.run(start_v)
            sims1 = model.run(v_hat, group, doc) if is_held else model.run(v_hat)
            for d, (tw0, cal0), (tw1, cal1) in zip(group, sims0, sims1, strict=True):
                g0 = cal0
                g1 = {ch: v_hat.get("gain." + ch, cal1[ch]) for ch in TWIST_CHANNELS}
                wins = ((0.0, 2.0), *REPORT_WINDOWS_S) if is_held else REPORT_WINDOWS_S
                # the report windows within the fit window (0-4 s: 0-1, 1-4, 0-4)
                clipped = dict.fromkeys((a, min(b, window_s[1])) for a, b in wins
                                        if a < window_s[1])
                for w in clipped:
                    b, a = _nrmse(d, tw0, g0, w), _nrmse(d, tw1, g1, w)
                    fits += [ChannelFit(d.measured.source, ch, w, b[ch], a[ch], is_held)
                             for ch in TWIST_CHANNELS]
                cycles.append(_cycles(d, tw1, g1["axle_left"]))
                traces.append(Trace(d.measured.source, is_held, d.t_s,
                                    _calibrated(d, tw1, g1), tw0, tw1))
    finally:
        model.close()
    combined = combined_values(params, u_hat, cov, fitted, doc)
    return IdentifyResult(
        values=fitted, correlation=corr, nrmse=tuple(fits), cycles=tuple(cycles),
        warnings=(*warnings, *split_warnings(combined)), refused=tuple(refused),
        recordings=tuple(names),
        held_out=tuple(d.measured.source for d in held), cost_before=cost_before,
        cost_after=float(0.5 * r_hat @ r_hat), n_solves=model.n_solves,
        solve_wall_s=model.solve_wall_s, wall_s=time.perf_counter() - wall0,
        setup_solves=model.setup_solves,
        document=with_values(doc, v_hat), traces=tuple(traces),
        combined=combined)


def identified_header(result: IdentifyResult, start: str) -> str:
    """TOML comment lines: what was identified, from what, with standard errors."""
    lines = [f"# Identified by 'rigtwin identify' from {', '.join(result.recordings)}",
             f"# (start: {start}; exact solver, {result.n_solves} solves).",
             "# name = value +- standard error (start value; recordings that inform it):"]
    for v in result.values:
        if v.group == STATE_GROUP:  # a rocking test's start, not a value of the file
            continue
        lines.append(f"#   {v.name} = {v.value:.6g} +- {v.se:.3g} (start {v.start:.6g}; "
                     f"{', '.join(v.informed_by) or 'none'})")
    lines += [f"#   {name} = {v:.6g} (held at a known value: --set)" for name, v in result.held]
    gains = [v for v in result.values if v.group == "gains"]
    if gains:
        lines.append("# gauge gains are not model parameters: give them to replay in a rig file "
                     "[gauges] table")
    lines += [f"#   ({v.name} = {v.value:.6g} +- {v.se:.3g}, start {v.start:.6g}: not a key of "
              "the file)" for v in result.combined]
    lines += [f"# warning: {w}" for w in result.warnings]
    return "\n".join(lines) + "\n\n"
