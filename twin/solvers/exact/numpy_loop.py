"""The exact solver's event loop in numpy (used when numba is missing, or chosen explicitly).

Segment machinery of :mod:`twin.solvers.exact.solver`: the closed-form motion of one regime from one
state (:class:`_Segment`), certified root-free intervals, safeguarded Newton refinement, safe-step
marching. :func:`run_numpy` is the whole run; :class:`twin.solvers.exact.solver.ExactSolver` wraps
its result. Nothing here does I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin.errors import SolverError
from twin.solvers.exact.regime import Regime

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
State = tuple[int, ...]

_TIME_TOL_S = 1e-14  # root location tolerance
_MIN_INTERVAL_S = 1e-13  # below this an uncertain interval is taken as a grazing touch, no event
_SPLIT = 8  # sub-intervals per refinement level
_CHUNK0, _CHUNK_MAX = 8, 4096  # output samples per chunk of one segment (doubling)
_MARCH_MAX = 400  # safe steps per interval before falling back to subdivision
_POW3 = np.arange(3.0)[:, None]  # tau ** _POW3 = rows 1, tau, tau^2
_LOOK_SAMPLES, _LOOK_STEPS = 16, 24  # look-ahead window of a new segment


@dataclass(frozen=True)
class NumpyRun:
    """What :func:`run_numpy` hands back: samples filled up to ``k_out``, the end state,
    the state timeline and the events as (t_s, clearance, new_side, old_side, rel_velocity)."""

    theta_out: FloatArray
    omega_out: FloatArray
    k_out: int
    theta_end: FloatArray
    omega_end: FloatArray
    state_t: list[float]
    states: list[State]
    events: list[tuple[float, int, int, int, float]]
    friction_t: list[float]
    friction_states: list[State]


class _Segment:
    """Closed-form motion from one state under one constant torque in one regime.

    Stacked layout: rows [theta (n); omega (n)] = Re(g2 @ exp(lambda tau)) + q2 @ [1, tau, tau^2]
    and rows [h (e); h' (e)] of the watched functions likewise with eg2, eq2.
    """

    __slots__ = ("e", "eg2", "eq2", "g2", "lam", "lam_re", "m2w", "n", "p2abs", "q2")

    def __init__(self, reg: Regime, theta: FloatArray, omega: FloatArray,
                 torque: FloatArray) -> None:
        self.lam = reg.lam
        self.lam_re = reg.lam_re
        self.n = theta.size
        u = np.concatenate((theta, omega, torque))
        xi = reg.xi_map @ u
        self.g2 = reg.psi2 * xi
        self.q2 = (reg.q2_map @ u).reshape(2 * self.n, 3)
        self.e = e = reg.ev_kappa.size
        self.eg2 = reg.ev_psi2 * xi
        eq2 = (reg.eq2_map @ u).reshape(2 * e, 3)
        eq2[:e, 0] += reg.ev_kappa
        self.eq2 = eq2
        self.m2w = reg.ev_m2 * np.abs(xi)
        self.p2abs = 2.0 * np.abs(eq2[:e, 2])


    def state_at(self, tau: float) -> tuple[FloatArray, FloatArray]:
        x = (self.g2 @ np.exp(self.lam * tau)).real + self.q2 @ np.array((1.0, tau, tau * tau))
        return x[: self.n], x[self.n :]

    def states_from(self, e: ComplexArray, tau: FloatArray) -> FloatArray:
        """Stacked [theta; omega] from exp(lambda tau) (h, k) at times tau, shape (2n, k)."""
        v = tau ** _POW3
        out: FloatArray = (self.g2 @ e).real + self.q2 @ v
        return out

    def events_from(self, e: ComplexArray, tau: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Watched functions and slopes from exp(lambda tau) (h, k), each shape (e, k)."""
        v = tau ** _POW3
        x = (self.eg2 @ e).real + self.eq2 @ v
        return x[: self.e], x[self.e :]

    def events_at(self, tau: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Watched functions and slopes at times tau, each shape (e, k)."""
        v = tau ** _POW3
        x = (self.eg2 @ np.exp(np.multiply.outer(self.lam, tau))).real + self.eq2 @ v
        return x[: self.e], x[self.e :]

    def bound2(self, tau_left: FloatArray) -> FloatArray:
        """Upper bound of |h''| on intervals starting at tau_left, shape (e, k)."""
        out: FloatArray = self.m2w @ np.exp(np.multiply.outer(self.lam_re, tau_left))
        out += self.p2abs[:, None]
        return out

    def event_scalar(self, i: int, tau: float) -> tuple[float, float]:
        x = (self.eg2[i :: self.e] @ np.exp(self.lam * tau)).real
        q = self.eq2[i :: self.e]
        return (float(x[0]) + q[0, 0] + tau * (q[0, 1] + tau * q[0, 2]),
                float(x[1]) + q[1, 0] + tau * q[1, 1])


def _exp_grid(lam: ComplexArray, tau: FloatArray, dt: float) -> ComplexArray:
    """exp(lambda tau) for sorted tau, shape (h, k); powers of exp(lambda dt) on a uniform grid."""
    k = tau.size
    if dt <= 0.0 or k < 16:
        return np.exp(np.multiply.outer(lam, tau))
    out = np.empty((lam.size, k), dtype=complex)
    out[:, 0] = np.exp(lam * tau[0])
    zk = np.exp(lam * dt)[:, None]
    done = 1
    while done < k:  # doubling: columns [done, 2 done) from [0, done)
        m = min(done, k - done)
        np.multiply(out[:, :m], zk, out=out[:, done : done + m])
        zk = zk * zk
        done += m
    return out


def _certified(
    ha: FloatArray,
    hpa: FloatArray,
    hb: FloatArray,
    hpb: FloatArray,
    m2: FloatArray,
    length: FloatArray,
) -> NDArray[np.bool_]:
    """True where h stays positive on [a, b] given |h''| <= m2 (all arrays broadcast)."""
    m2 = np.maximum(m2, 1e-300)
    ha = np.maximum(ha, 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        s_left = (hpa + np.sqrt(hpa * hpa + 2.0 * m2 * ha)) / m2
        s_right = (-hpb + np.sqrt(hpb * hpb + 2.0 * m2 * np.maximum(hb, 0.0))) / m2
    ok: NDArray[np.bool_] = (hb > 0.0) & (s_left + s_right > length)
    return ok


def _newton_root(seg: _Segment, i: int, lo: float, hi: float) -> float:
    """Root of watched function i in [lo, hi] with h(lo) >= 0 > h(hi) (safeguarded Newton)."""
    tau = hi
    h, hp = seg.event_scalar(i, tau)
    for _ in range(200):
        cand = tau - h / hp if hp != 0.0 else 0.5 * (lo + hi)
        if not lo < cand < hi:
            cand = 0.5 * (lo + hi)
        step = abs(cand - tau)
        tau = cand
        h, hp = seg.event_scalar(i, tau)
        if h >= 0.0:
            lo = tau
        else:
            hi = tau
        if step <= _TIME_TOL_S or hi - lo <= _TIME_TOL_S:
            break
    return tau

_CERTIFIED, _EVENT, _STOPPED = 0, 1, 2


def _march(
    seg: _Segment, a: float, b: float, h: FloatArray, hp: FloatArray, m2: FloatArray,
    max_steps: int = 400,
) -> tuple[int, float, int]:
    """Step from a towards b by distances that provably contain no root.

    From values h >= 0 and slopes h' at tau, and |h''| <= M on [a, b], no function can reach
    zero before tau + s with s the positive root of h + h' s - M s^2 / 2. Near a crossing the
    steps shrink like Newton steps (quadratic convergence) but never overshoot, so the earliest
    root is found.

    Returns
    -------
    (_CERTIFIED, b, -1) when b is reached, (_EVENT, tau, function) at a root, or
    (_STOPPED, tau, -1) after max_steps (no root before tau).
    """
    lam, e = seg.lam, seg.e
    aug = np.hstack((seg.eg2, seg.eq2))  # one product gives h and h' with their polynomials
    nh = lam.size
    buf = np.ones(nh + 3, dtype=complex)
    hl, hpl = h.tolist(), hp.tolist()
    ml = [max(v, 1e-300) for v in m2.tolist()]
    tau = a
    sqrt = math.sqrt
    for _ in range(max_steps):
        best, ib = math.inf, -1
        for i in range(e):
            hi = hl[i] if hl[i] > 0.0 else 0.0
            d = hpl[i]
            r = sqrt(d * d + 2.0 * ml[i] * hi)
            si = 2.0 * hi / (r - d) if d < 0.0 else (d + r) / ml[i]
            if si < best:
                best, ib = si, i
        if tau + best >= b:
            return _CERTIFIED, b, -1
        if best <= _TIME_TOL_S:
            return _EVENT, tau + best, ib
        tau += best
        buf[:nh] = np.exp(lam * tau)
        buf[nh + 1] = tau
        buf[nh + 2] = tau * tau
        x = (aug @ buf).real.tolist()
        hl, hpl = x[:e], x[e:]
    return _STOPPED, tau, -1


def _first_event(
    seg: _Segment, nodes: FloatArray, h: FloatArray, hp: FloatArray, m2: FloatArray
) -> tuple[float, int] | None:
    """Earliest root of any watched function on the node grid, or None (certified free)."""
    a, b = nodes[:-1], nodes[1:]
    ha, hpa, hb, hpb = h[:, :-1], hp[:, :-1], h[:, 1:], hp[:, 1:]
    root = (ha >= 0.0) & (hb < 0.0)
    flagged = np.flatnonzero((root | ~_certified(ha, hpa, hb, hpb, m2, b - a)).any(axis=0))
    for k in flagged.tolist():
        status, tau, i = _march(
            seg, float(a[k]), float(b[k]), ha[:, k], hpa[:, k], m2[:, k], _MARCH_MAX
        )
        if status == _CERTIFIED:
            continue
        if status == _EVENT:
            return tau, i
        sl = slice(k, k + 1)
        res = _subdivide(seg, a[sl], b[sl], ha[:, sl], hpa[:, sl], hb[:, sl], hpb[:, sl])
        if res is not None:
            return res
    return None


def _subdivide(
    seg: _Segment, a: FloatArray, b: FloatArray, ha: FloatArray, hpa: FloatArray,
    hb: FloatArray, hpb: FloatArray,
) -> tuple[float, int] | None:
    """Fallback of _first_event: vectorised bisection into _SPLIT parts, then Newton."""
    while a.size:
        m2 = seg.bound2(a)
        length = b - a
        big = (length > _MIN_INTERVAL_S)[None, :]
        root = (ha >= 0.0) & (hb < 0.0)
        # A sign change is refined only where h is provably decreasing (one root): otherwise
        # an earlier pair of crossings could hide inside the same interval.
        single = (hpa + hpb + m2 * length < 0.0) | ~big
        unsure = (~root & ~_certified(ha, hpa, hb, hpb, m2, length)) | (root & ~single)
        unsure &= big
        root_any = np.asarray(root.any(axis=0), dtype=bool)
        unsure_any = np.asarray(unsure.any(axis=0), dtype=bool)
        flagged = np.flatnonzero(root_any | unsure_any)
        if flagged.size == 0:
            return None
        k = int(flagged[0])
        if not unsure_any[k]:
            best: tuple[float, int] | None = None
            for i in np.flatnonzero(root[:, k]):
                t = _newton_root(seg, int(i), float(a[k]), float(b[k]))
                if best is None or t < best[0]:
                    best = (t, int(i))
            return best
        # Subdivide every flagged interval up to the first clean root interval.
        clean = np.flatnonzero(root_any & ~unsure_any)
        stop = int(clean[0]) if clean.size else a.size - 1
        sel = flagged[flagged <= stop]
        frac = np.arange(_SPLIT + 1) / _SPLIT
        sub = a[sel, None] + (b[sel] - a[sel])[:, None] * frac[None, :]  # (s, SPLIT+1)
        inner = sub[:, 1:-1].ravel()
        hi_in, hpi_in = seg.events_at(inner)
        ne = ha.shape[0]
        hs = np.empty((ne, sel.size, _SPLIT + 1))
        hps = np.empty_like(hs)
        hs[:, :, 0], hps[:, :, 0] = ha[:, sel], hpa[:, sel]
        hs[:, :, -1], hps[:, :, -1] = hb[:, sel], hpb[:, sel]
        hs[:, :, 1:-1] = hi_in.reshape(ne, sel.size, _SPLIT - 1)
        hps[:, :, 1:-1] = hpi_in.reshape(ne, sel.size, _SPLIT - 1)
        a, b = sub[:, :-1].ravel(), sub[:, 1:].ravel()
        ha, hpa = hs[:, :, :-1].reshape(ne, -1), hps[:, :, :-1].reshape(ne, -1)
        hb, hpb = hs[:, :, 1:].reshape(ne, -1), hps[:, :, 1:].reshape(ne, -1)
    return None


def _uniform_step(t_out: FloatArray) -> float:
    """Step of a uniform output grid, or 0.0 when it is not uniform (exp evaluated directly)."""
    steps = np.diff(t_out)
    dt_out = float(steps.mean()) if steps.size else 0.0
    if steps.size and np.abs(steps - dt_out).max() > 1e-9 * dt_out:
        return 0.0
    return dt_out


def run_numpy(
    regime: Callable[[State], Regime],
    g: FloatArray,
    name: str,
    theta0: FloatArray,
    omega0: FloatArray,
    state0: State,
    schedule_t_s: FloatArray,
    schedule_torque_nm: FloatArray,
    t_out: FloatArray,
    duration_s: float,
    max_events: int,
    n_clear: int | None = None,
    stiction_nm: list[float] | None = None,
) -> NumpyRun:
    """The event loop in numpy: integrate from t = 0 to duration_s, sampling at t_out.

    ``regime(state)`` gives the (cached) regime of a regime state, ``g`` (n_clearance, n_dof)
    the gap vectors; ``name`` goes into error messages. With friction elements the state holds
    ``n_clear`` clearance entries, then one per friction element, whose holding limits are
    ``stiction_nm``; their stick/slip switches go into ``friction_t`` / ``friction_states``,
    not into the contact events.
    """
    nc = len(state0) if n_clear is None else n_clear
    limits = stiction_nm or []
    n = g.shape[1]
    dt_out = _uniform_step(t_out)
    n_out = t_out.size
    theta_out = np.empty((n, n_out))
    omega_out = np.empty((n, n_out))
    theta = np.array(theta0, dtype=float)
    omega = np.array(omega0, dtype=float)
    state = tuple(int(s) for s in state0)
    t = 0.0
    k_out = 0  # next output sample to fill
    events: list[tuple[float, int, int, int, float]] = []
    state_t = [0.0]
    states = [state[:nc]]
    friction_t: list[float] = []
    friction_states: list[State] = []
    breaks = [*list(schedule_t_s[1:]), math.inf]
    k_sched = 0
    zero_len = 0
    while True:
        while breaks[k_sched] <= t:
            k_sched += 1
        t_in_end = min(breaks[k_sched], duration_s)
        if limits:
            settled = _settle(regime, state, nc, limits, theta, omega,
                              schedule_torque_nm[k_sched])
            if settled != state or not friction_t:
                state = settled
                friction_t.append(t)
                friction_states.append(state[nc:])
        reg = regime(state)
        seg = _Segment(reg, theta, omega, schedule_torque_nm[k_sched] + reg.offset_torque)
        span = t_in_end - t
        chunk = _CHUNK0
        tau_lo = 0.0
        event: tuple[float, int] | None = None
        last = t_in_end >= duration_s
        # Look ahead by safe steps first: after an impact the next event is often within
        # a few output steps, and then the vectorised chunk machinery is not worth its cost.
        k2 = min(k_out + _LOOK_SAMPLES, n_out - 1)
        horizon = min(span, float(t_out[k2]) - t) if n_out else span
        if horizon <= 0.0:
            horizon = span
        x0 = seg.eq2[:, 0] + seg.eg2.real.sum(axis=1)
        status, tau_r, i_r = _march(
            seg, 0.0, horizon, np.maximum(x0[: seg.e], 0.0), x0[seg.e :],
            seg.m2w.sum(axis=1) + seg.p2abs, _LOOK_STEPS,
        )
        if status == _EVENT:
            event = (tau_r, i_r)
        k_end = k_out + int(np.searchsorted(t_out[k_out : k2 + 1] - t, tau_r, "left"))
        if k_end > k_out:
            samp = t_out[k_out:k_end] - t
            x = seg.states_from(np.exp(np.multiply.outer(seg.lam, samp)), samp)
            theta_out[:, k_out:k_end] = x[:n]
            omega_out[:, k_out:k_end] = x[n:]
            k_out = k_end
        tau_lo = tau_r
        while event is None and tau_lo < span:
            cand = t_out[k_out : k_out + chunk] - t
            samp = cand[cand <= span] if last else cand[cand < span]
            m = samp.size
            more = m == chunk and k_out + chunk < n_out
            tau_hi = float(samp[-1]) if more and samp[-1] < span else span
            head = not (m and samp[0] == tau_lo)
            tail = tau_hi > (samp[-1] if m else tau_lo)
            parts_t = [np.array([tau_lo])] if head else []
            parts_e = [np.exp(seg.lam * tau_lo)[:, None]] if head else []
            if m:
                parts_t.append(samp)
                parts_e.append(_exp_grid(seg.lam, samp, dt_out))
            if tail:
                parts_t.append(np.array([tau_hi]))
                parts_e.append(np.exp(seg.lam * tau_hi)[:, None])
            nodes = np.concatenate(parts_t) if len(parts_t) > 1 else parts_t[0]
            e_nodes = np.hstack(parts_e) if len(parts_e) > 1 else parts_e[0]
            event = None
            if nodes.size > 1:
                h, hp = seg.events_from(e_nodes, nodes)
                if tau_lo == 0.0:
                    h[:, 0] = np.maximum(h[:, 0], 0.0)
                m2 = seg.m2w @ np.abs(e_nodes[:, :-1]) + seg.p2abs[:, None]
                event = _first_event(seg, nodes, h, hp, m2)
            keep = m if event is None else int(np.searchsorted(samp, event[0], "left"))
            if keep:
                c0 = 1 if head else 0
                x = seg.states_from(e_nodes[:, c0 : c0 + keep], samp[:keep])
                theta_out[:, k_out : k_out + keep] = x[:n]
                omega_out[:, k_out : k_out + keep] = x[n:]
                k_out += keep
            if event is not None or tau_hi >= span:
                break
            tau_lo = tau_hi
            chunk = min(2 * chunk, _CHUNK_MAX)
        if event is None:
            theta, omega = seg.state_at(span)
            t = t_in_end
            if t >= duration_s:
                break
            continue
        tau_e, i_ev = event
        theta, omega = seg.state_at(tau_e)
        zero_len = zero_len + 1 if tau_e <= _TIME_TOL_S else 0
        if zero_len > 50 or len(events) >= max_events:
            raise SolverError(
                f"{name}: contact chatter at t = {t:.9g} s "
                f"({len(events)} events); use a reference solver"
            )
        t = t + tau_e
        ci = reg.ev_clearance[i_ev]
        new = list(state)
        old_side = new[ci]
        new[ci] = reg.ev_new_side[i_ev]
        if ci >= nc:  # a friction element: stuck or sliding from now on
            if new[ci] == 0:  # sliding element at rest: sticks, or reverses beyond stiction
                new[ci] = _stick_or_slip(regime, tuple(new), ci, nc, limits[ci - nc], theta,
                                         omega, schedule_torque_nm[k_sched])
            state = tuple(new)
            friction_t.append(t)
            friction_states.append(state[nc:])
            continue
        state = tuple(new)
        events.append((t, ci, new[ci], old_side, float(g[ci] @ omega)))
        state_t.append(t)
        states.append(state[:nc])
    return NumpyRun(theta_out, omega_out, k_out, theta, omega, state_t, states, events,
                    friction_t, friction_states)


def _holding(regime: Callable[[State], Regime], state: State, ei: int, nc: int,
             theta: FloatArray, omega: FloatArray, torque: FloatArray) -> float:
    """Torque stuck friction element ``ei`` (state 0 in ``state``) needs to stay stuck."""
    reg = regime(state)
    k = sum(1 for s in state[nc:ei] if s == 0)
    return float(reg.holding_torque(theta, omega, torque + reg.offset_torque)[k])


def _stick_or_slip(regime: Callable[[State], Regime], candidate: State, ei: int, nc: int,
                   limit: float, theta: FloatArray, omega: FloatArray,
                   torque: FloatArray) -> int:
    """0 when element ``ei`` can stick (|holding torque| <= limit), else the sliding direction
    (against the holding torque it would need)."""
    lam = _holding(regime, candidate, ei, nc, theta, omega, torque)
    return 0 if abs(lam) <= limit else (-1 if lam > 0.0 else 1)


def _settle(regime: Callable[[State], Regime], state: State, nc: int, limits: list[float],
            theta: FloatArray, omega: FloatArray, torque: FloatArray) -> State:
    """Release stuck friction elements whose holding torque exceeds the limit at a segment
    start (a torque step, the initial state): the one furthest beyond its limit first."""
    for _ in range(len(limits) + 1):
        worst, side, over = -1, 0, 0.0
        for ei in range(nc, len(state)):
            if state[ei] != 0:
                continue
            lam = _holding(regime, state, ei, nc, theta, omega, torque)
            excess = abs(lam) - limits[ei - nc]
            if excess > over:
                worst, side, over = ei, (-1 if lam > 0.0 else 1), excess
        if worst < 0:
            return state
        new = list(state)
        new[worst] = side
        state = tuple(new)
    return state
