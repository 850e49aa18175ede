"""Compiled inner loop of the exact solver (numba), the same algorithm as
:mod:`twin.solvers.exact.solver`.

The whole run (segment set-up from the per-regime linear maps, certified search for the earliest
crossing, root refinement, output sampling and the regime switch) runs in one compiled call over
regime tables padded to common sizes (:class:`twin.solvers.exact.regime.ExactTables`). Between
two output samples a watched function is certified free of roots from its values and slopes at
both ends and the bound ``M`` on its second derivative; an uncertain interval is crossed by safe
steps (the positive root of ``h + h' s - M s^2 / 2``), which converge to the earliest root
without overshooting it.

Friction elements (:class:`twin.solvers.exact.regime.FrictionTables`) follow the numpy loop's
decisions in its order: a sliding element at rest sticks if its holding torque is within the
limit, else reverses; at each segment start stuck elements beyond their limit are released. A
regime not built yet stops the run at the top of its segment (status NEED) with the loop state
in ``info``, so that Python can build it and resume exactly where it stopped.

Peaks mode (:func:`run_peaks`, a sweep's metrics): at the end of every segment the loop hands
that segment's closed-form coefficients to :func:`twin.solvers.exact.peaks.output_peaks`, which
raises the running maxima of a few linear outputs; no sample or event record is needed for them.

Only imported when numba is installed; :mod:`twin.solvers.exact.solver` keeps the pure-numpy path.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numba
import numpy as np

from twin.solvers.exact import peaks as _peaks_module
from twin.solvers.exact.kernelcache import refresh_stale_cache
from twin.solvers.exact.peaks import output_peaks
from twin.solvers.exact.regime import FrictionTables

if TYPE_CHECKING:
    from twin.solvers.exact.regime import ExactTables

OK, FULL, CHATTER, BAD_REGIME, STUCK, NEED = 0, 1, 2, 3, 4, 5
INFO_SIZE = 9
_VALID, _FAILED = 1, 0  # ExactTables.valid (anything else: not built yet)
_TIME_TOL_S = 1e-14
_MARCH_STEPS = 1_000_000  # per interval; far beyond any real case (steps shrink geometrically)
_REANCHOR = 64  # output samples between direct exp evaluations of the modal factors


@numba.njit(cache=True, fastmath=False)
def _eval_events(
    ne: int, nh: int, egr: np.ndarray, egi: np.ndarray, egpr: np.ndarray, egpi: np.ndarray,
    eq: np.ndarray, eqp: np.ndarray, m2w: np.ndarray, p2abs: np.ndarray,
    er: np.ndarray, ei: np.ndarray, tau: float, h: np.ndarray, hp: np.ndarray, m2: np.ndarray,
    mag: np.ndarray,
) -> None:
    for i in range(ne):
        s = eq[i, 0] + tau * (eq[i, 1] + tau * eq[i, 2])
        sp = eqp[i, 0] + tau * (eqp[i, 1] + tau * eqp[i, 2])
        sm = p2abs[i]
        for j in range(nh):
            s += egr[i, j] * er[j] - egi[i, j] * ei[j]
            sp += egpr[i, j] * er[j] - egpi[i, j] * ei[j]
            sm += m2w[i, j] * mag[j]
        h[i] = s
        hp[i] = sp
        m2[i] = sm if sm > 1e-300 else 1e-300


@numba.njit(cache=True)
def _exp_at(nh: int, lr: np.ndarray, li: np.ndarray, tau: float, er: np.ndarray,
            ei: np.ndarray, mag: np.ndarray) -> None:
    """exp(lambda tau) into er + i ei, its modulus into mag (tau finite)."""
    for j in range(nh):
        # cos and sin of one argument side by side, without branches: LLVM fuses them into
        # one sincos call (the same bits; 2x faster than skipping them for real modes, as
        # exp(+-0) = cos(+-0) = 1 and sin(+-0) = +-0 give real modes the same bits anyway)
        x = li[j] * tau
        c = math.cos(x)
        s = math.sin(x)
        a = math.exp(lr[j] * tau)
        mag[j] = a
        er[j] = a * c
        ei[j] = a * s


@numba.njit(cache=True)
def _safe_step(ne: int, h: np.ndarray, hp: np.ndarray, m2: np.ndarray) -> float:
    """Distance over which no watched function can reach zero: min positive root of
    h + h' s - M s^2 / 2 (h clamped at 0)."""
    best = math.inf
    for i in range(ne):
        h0 = h[i] if h[i] > 0.0 else 0.0
        d = hp[i]
        r = math.sqrt(d * d + 2.0 * m2[i] * h0)
        st = 2.0 * h0 / (r - d) if d < 0.0 else (d + r) / m2[i]
        if st < best:
            best = st
    return best


@numba.njit(cache=True)
def _holding(ft: FrictionTables, r: int, f: int, theta: np.ndarray, omega: np.ndarray,
             torque: np.ndarray) -> float:
    """Torque stuck friction element f needs in regime r (torque: the schedule's)."""
    n = theta.size
    s = ft.hold_off[r, f]
    for k in range(n):
        s += (ft.hold_map[r, f, k] * theta[k] + ft.hold_map[r, f, n + k] * omega[k]
              + ft.hold_map[r, f, 2 * n + k] * torque[k])
    return s


@numba.njit(cache=True)
def run_kernel(
    tables: ExactTables,
    theta0: np.ndarray, omega0: np.ndarray, reg0: int, breaks: np.ndarray,
    torques: np.ndarray, t_out: np.ndarray, dt_out: float, duration: float, max_events: int,
    theta_out: np.ndarray, omega_out: np.ndarray, ev_t: np.ndarray, ev_fn: np.ndarray,
    ev_reg: np.ndarray, ev_vel: np.ndarray, x_end: np.ndarray, info: np.ndarray,
) -> int:
    """:func:`run_loop` without friction elements (info: the first 5 entries)."""
    nr = tables.valid.size
    n = theta0.size
    ft = FrictionTables(np.zeros((nr, 0, 3 * n)), np.zeros((nr, 0)),
                        np.zeros((nr, 0, 3), dtype=np.int64), np.zeros((nr, 0), dtype=np.int64),
                        np.zeros(0))
    full = np.zeros(INFO_SIZE)
    status = run_loop(tables, ft, theta0, omega0, reg0, breaks, torques, t_out, dt_out,
                      duration, max_events, theta_out, omega_out, ev_t, ev_fn, ev_reg, ev_vel,
                      np.empty(1), np.empty(1, dtype=np.int64), x_end, full,
                      np.zeros((0, 2 * n)), np.zeros((0, 2 * n)), np.zeros(0))
    for k in range(5):
        info[k] = full[k]
    return status


@numba.njit(cache=True)
def run_loop(
    tables: ExactTables, ft: FrictionTables,
    theta0: np.ndarray, omega0: np.ndarray, reg0: int, breaks: np.ndarray,
    torques: np.ndarray, t_out: np.ndarray, dt_out: float, duration: float, max_events: int,
    theta_out: np.ndarray, omega_out: np.ndarray, ev_t: np.ndarray, ev_fn: np.ndarray,
    ev_reg: np.ndarray, ev_vel: np.ndarray, fr_t: np.ndarray, fr_reg: np.ndarray,
    x_end: np.ndarray, info: np.ndarray, out_c: np.ndarray, out_d: np.ndarray,
    peaks: np.ndarray,
) -> int:
    """Integrate one run, or resume one; returns OK, FULL, CHATTER, BAD_REGIME, STUCK or NEED.

    theta_out, omega_out (n, n_out) receive the samples ((n, 0): none kept, t_out then only
    guides the search); ev_* the contact events, fr_t / fr_reg
    the friction elements' timeline (time, regime entered); x_end the final [theta; omega].
    info (INFO_SIZE,) holds the loop state in and out: [number of events, next unfilled output
    sample, regime, t, safe steps taken, timeline entries, zero-length segments, pending
    stick-or-slip element + 1, regime at fault]. NEED: regime info[8] is UNBUILT; the run
    stopped at the top of a segment, and build it, then call again with theta0, omega0 = x_end,
    reg0 = info[2] and the same info to resume. BAD_REGIME: regime info[8] failed.
    out_c, out_d (k, 2n), peaks (k,): peaks mode (k = 0: off); each segment raises peaks[k] to
    the maximum |out_c[k] @ x + out_d[k] @ dx/dt| over it (:func:`peaks.output_peaks`).
    """
    (lam_r, lam_i, nh_r, psi2_r, psi2_i, xi_map_r, xi_map_i, q2_map, evh_r, evh_i, evhp_r,
     evhp_i, eq_map, eqp_map, kappa, ev_m2, ne_r, offset, valid, trans, ev_clear,
     gmat, q2_nz, q2_nnz, eq_nz, eq_nnz, eqp_nz, eqp_nnz) = tables  # ExactTables's order
    n = theta0.size
    n2, n3 = 2 * n, 3 * n
    hmax = lam_r.shape[1]
    emax = kappa.shape[1]
    n_out = t_out.size
    store = theta_out.shape[1] >= n_out  # else t_out only guides the search (peaks mode)
    cap = ev_t.size
    u = np.empty(n3)
    xr = np.empty(hmax)
    xim = np.empty(hmax)
    xabs = np.empty(hmax)
    gr = np.empty((n2, hmax))
    gi = np.empty((n2, hmax))
    q2 = np.empty((n2, 3))
    grt = np.empty((hmax, n2))
    git = np.empty((hmax, n2))
    q2t = np.empty((3, n2))
    xo = np.empty(n2)
    egr = np.empty((emax, hmax))
    egi = np.empty((emax, hmax))
    egpr = np.empty((emax, hmax))
    egpi = np.empty((emax, hmax))
    eq = np.empty((emax, 3))
    eqp = np.empty((emax, 3))
    m2w = np.empty((emax, hmax))
    p2abs = np.empty(emax)
    era = np.empty(hmax)
    eia = np.empty(hmax)
    erb = np.empty(hmax)
    eib = np.empty(hmax)
    zr_t = np.empty((valid.size, hmax))
    zi_t = np.empty((valid.size, hmax))
    zm_t = np.empty((valid.size, hmax))
    zdone = np.zeros(valid.size, dtype=np.bool_)
    zr = zr_t[0]
    zi = zi_t[0]
    zm = zm_t[0]
    ha = np.empty(emax)
    hpa = np.empty(emax)
    ma = np.empty(emax)
    hb = np.empty(emax)
    hpb = np.empty(emax)
    mb = np.empty(emax)
    hs = np.empty(emax)
    hps = np.empty(emax)
    ms = np.empty(emax)
    maga = np.empty(hmax)
    magb = np.empty(hmax)
    mags = np.empty(hmax)
    zm = np.empty(hmax)
    ers = np.empty(hmax)
    eis = np.empty(hmax)
    nk = out_c.shape[0]
    lam_c = np.empty(hmax, dtype=np.complex128)
    amp_c = np.empty(hmax, dtype=np.complex128)
    zs_c = np.empty(hmax, dtype=np.complex128)
    es_c = np.empty(hmax, dtype=np.complex128)
    nc = gmat.shape[0]
    nf = ft.limit.size
    fcap = fr_t.size
    theta = theta0.copy()
    omega = omega0.copy()
    reg = reg0
    n_ev = int(info[0])
    k_out = int(info[1])
    t = info[3]
    n_steps = int(info[4])
    n_fr = int(info[5])
    zero_len = int(info[6])
    pending = int(info[7]) - 1
    k_sched = 0
    status = OK
    at_fault = -1
    while True:
        while breaks[k_sched] <= t:
            k_sched += 1
        t_in_end = min(breaks[k_sched], duration)
        if nf > 0:
            # The numpy loop's friction decisions, in its order: stick or reverse at a
            # velocity zero, then release stuck elements beyond their limit (the worst first).
            tq = torques[k_sched]
            if pending >= 0:
                if valid[reg] != _VALID:
                    at_fault = reg
                    status = NEED if valid[reg] != _FAILED else BAD_REGIME
                    break
                lam = _holding(ft, reg, pending, theta, omega, tq)
                if abs(lam) > ft.limit[pending]:
                    reg = ft.fswap[reg, pending, 0 if lam > 0.0 else 2]
                pending = -1
                if n_fr >= fcap:
                    status = FULL
                    break
                fr_t[n_fr] = t
                fr_reg[n_fr] = reg
                n_fr += 1
            top = reg
            for _ in range(nf + 1):
                if valid[reg] != _VALID:
                    at_fault = reg
                    status = NEED if valid[reg] != _FAILED else BAD_REGIME
                    break
                worst = -1
                side = 0
                over = 0.0
                for f in range(nf):
                    if ft.fside[reg, f] != 0:
                        continue
                    lam = _holding(ft, reg, f, theta, omega, tq)
                    excess = abs(lam) - ft.limit[f]
                    if excess > over:
                        worst = f
                        side = -1 if lam > 0.0 else 1
                        over = excess
                if worst < 0:
                    break
                reg = ft.fswap[reg, worst, side + 1]
            if status != OK:
                reg = top  # resumed from the top of the segment: the release is redone
                break
            if reg != top or n_fr == 0:
                if n_fr >= fcap:
                    status = FULL
                    break
                fr_t[n_fr] = t
                fr_reg[n_fr] = reg
                n_fr += 1
        if valid[reg] != _VALID:
            at_fault = reg
            status = NEED if valid[reg] != _FAILED else BAD_REGIME
            break
        nh = nh_r[reg]
        ne = ne_r[reg]
        # Segment coefficients: linear maps of u = [theta, omega, torque].
        for k in range(n):
            u[k] = theta[k]
            u[n + k] = omega[k]
            u[n2 + k] = torques[k_sched, k] + offset[reg, k]
        for j in range(nh):
            sr = 0.0
            si = 0.0
            for k in range(n3):
                sr += xi_map_r[reg, j, k] * u[k]
                si += xi_map_i[reg, j, k] * u[k]
            xr[j] = sr
            xim[j] = si
            xabs[j] = math.sqrt(sr * sr + si * si)
        # The polynomial maps are mostly exact zeros: sums over their nonzero columns only
        # (ExactTables.q2_nz; the same sums bit for bit).
        for row in range(n2):
            for j in range(nh):
                a, b = psi2_r[reg, row, j], psi2_i[reg, row, j]
                gr[row, j] = a * xr[j] - b * xim[j]
                gi[row, j] = a * xim[j] + b * xr[j]
                if store:
                    grt[j, row] = gr[row, j]
                    git[j, row] = gi[row, j]
            for p in range(3):
                s = 0.0
                rp = row * 3 + p
                for m in range(q2_nnz[reg, rp]):
                    k = q2_nz[reg, rp, m]
                    s += q2_map[reg, rp, k] * u[k]
                q2[row, p] = s
                q2t[p, row] = s
        for i in range(ne):
            for j in range(nh):
                a, b = evh_r[reg, i, j], evh_i[reg, i, j]
                egr[i, j] = a * xr[j] - b * xim[j]
                egi[i, j] = a * xim[j] + b * xr[j]
                a, b = evhp_r[reg, i, j], evhp_i[reg, i, j]
                egpr[i, j] = a * xr[j] - b * xim[j]
                egpi[i, j] = a * xim[j] + b * xr[j]
                m2w[i, j] = ev_m2[reg, i, j] * xabs[j]
            for p in range(3):
                s = 0.0
                for m in range(eq_nnz[reg, i, p]):
                    k = eq_nz[reg, i, p, m]
                    s += eq_map[reg, i, p, k] * u[k]
                sp = 0.0
                for m in range(eqp_nnz[reg, i, p]):
                    k = eqp_nz[reg, i, p, m]
                    sp += eqp_map[reg, i, p, k] * u[k]
                eq[i, p] = s
                eqp[i, p] = sp
            eq[i, 0] += kappa[reg, i]
            p2abs[i] = 2.0 * abs(eq[i, 2])
        if dt_out > 0.0:
            if not zdone[reg]:  # exp(lambda dt_out) depends on the regime only
                _exp_at(nh, lam_r[reg], lam_i[reg], dt_out, zr_t[reg], zi_t[reg], zm_t[reg])
                zdone[reg] = True
            zr = zr_t[reg]
            zi = zi_t[reg]
            zm = zm_t[reg]
        span = t_in_end - t
        last = t_in_end >= duration
        # Start of the segment; h is clamped at 0 (a function that just crossed sits on 0).
        tau_a = 0.0
        for j in range(nh):
            era[j] = 1.0
            eia[j] = 0.0
            maga[j] = 1.0
        _eval_events(ne, nh, egr, egi, egpr, egpi, eq, eqp, m2w, p2abs, era, eia, 0.0,
                     ha, hpa, ma, maga)
        for i in range(ne):
            if ha[i] < 0.0:
                ha[i] = 0.0
        horizon = _safe_step(ne, ha, hpa, ma)
        ev_tau = -1.0
        ev_i = -1
        prev_sample = -2
        since = 0
        while True:
            is_sample = False
            tau_b = span
            if k_out < n_out:
                tk = t_out[k_out] - t
                if tk < span or (last and tk <= span):
                    tau_b = tk
                    is_sample = True
            if is_sample and dt_out > 0.0 and prev_sample == k_out - 1 and since < _REANCHOR:
                for j in range(nh):
                    a = era[j] * zr[j] - eia[j] * zi[j]
                    eib[j] = era[j] * zi[j] + eia[j] * zr[j]
                    erb[j] = a
                    magb[j] = maga[j] * zm[j]
                since += 1
            else:
                _exp_at(nh, lam_r[reg], lam_i[reg], tau_b, erb, eib, magb)
                since = 0
            # No root before the horizon of the last evaluated node (its first safe step):
            # only nodes beyond it need the watched functions.
            if tau_b >= horizon:
                _eval_events(ne, nh, egr, egi, egpr, egpi, eq, eqp, m2w, p2abs, erb, eib, tau_b,
                             hb, hpb, mb, magb)
                # Certify [tau_a, tau_b] free of roots, function by function; when that
                # fails, the march ends where the uncertain functions' safe radii back from
                # tau_b begin (no root there either: the same certificate).
                length = tau_b - tau_a
                nact = 0
                back = math.inf
                for i in range(ne):
                    if hb[i] > 0.0:
                        h0 = ha[i] if ha[i] > 0.0 else 0.0
                        m = ma[i]
                        if h0 > 0.0 and h0 + length * (hpa[i] - 0.5 * m * length) > 0.0:
                            continue  # concave lower bound positive at both ends: no sqrt
                        sl = (hpa[i] + math.sqrt(hpa[i] * hpa[i] + 2.0 * m * h0)) / m
                        sr = (-hpb[i] + math.sqrt(hpb[i] * hpb[i] + 2.0 * m * hb[i])) / m
                        if sl + sr > length:
                            continue
                        if sr < back:
                            back = sr
                    else:
                        back = 0.0  # a root in the interval: the march finds it
                    nact += 1
                if nact > 0:
                    # Safe steps from tau_a; the bound is refreshed at every step (it decays).
                    tau = tau_a
                    lim = tau_b - back
                    for i in range(ne):
                        hs[i] = ha[i]
                        hps[i] = hpa[i]
                        ms[i] = ma[i]
                    found = False
                    done = False
                    for _ in range(_MARCH_STEPS):
                        best = math.inf
                        ib = -1
                        for i in range(ne):
                            h0 = hs[i] if hs[i] > 0.0 else 0.0
                            d = hps[i]
                            r = math.sqrt(d * d + 2.0 * ms[i] * h0)
                            st = 2.0 * h0 / (r - d) if d < 0.0 else (d + r) / ms[i]
                            if st < best:
                                best = st
                                ib = i
                        if tau + best >= tau_b or tau + best > lim:
                            done = True
                            break
                        if best <= _TIME_TOL_S:
                            found = True
                            ev_tau = tau + best
                            ev_i = ib
                            break
                        tau += best
                        n_steps += 1
                        _exp_at(nh, lam_r[reg], lam_i[reg], tau, ers, eis, mags)
                        _eval_events(ne, nh, egr, egi, egpr, egpi, eq, eqp, m2w, p2abs, ers, eis,
                                     tau, hs, hps, ms, mags)
                    if not (found or done):
                        status = STUCK
                        break
                    if found:
                        break
                tau_a = tau_b
                for i in range(ne):
                    ha[i] = hb[i]
                    hpa[i] = hpb[i]
                    ma[i] = mb[i]
                horizon = tau_a + _safe_step(ne, ha, hpa, ma)
            if is_sample and store:
                # Rows innermost (contiguous, vectorisable).
                tb2 = tau_b * tau_b
                for row in range(n2):
                    xo[row] = q2t[0, row] + tau_b * q2t[1, row] + tb2 * q2t[2, row]
                for j in range(nh):
                    a = erb[j]
                    b = eib[j]
                    for row in range(n2):
                        xo[row] += grt[j, row] * a - git[j, row] * b
                for row in range(n):
                    theta_out[row, k_out] = xo[row]
                    omega_out[row, k_out] = xo[n + row]
            if is_sample:
                prev_sample = k_out
                k_out += 1
            for j in range(nh):
                era[j] = erb[j]
                eia[j] = eib[j]
                maga[j] = magb[j]
            if not is_sample:
                break
        if status != OK:
            break
        tau_end = span if ev_i < 0 else ev_tau
        if nk > 0:
            output_peaks(out_c, out_d, nh, lam_r[reg], lam_i[reg], gr, gi, q2, tau_end, peaks,
                         lam_c, amp_c, zs_c, es_c)
        _exp_at(nh, lam_r[reg], lam_i[reg], tau_end, erb, eib, magb)
        for row in range(n2):
            s = q2[row, 0] + tau_end * (q2[row, 1] + tau_end * q2[row, 2])
            for j in range(nh):
                s += gr[row, j] * erb[j] - gi[row, j] * eib[j]
            if row < n:
                theta[row] = s
            else:
                omega[row - n] = s
        if ev_i < 0:
            t = t_in_end
            if t >= duration:
                break
            continue
        zero_len = zero_len + 1 if ev_tau <= _TIME_TOL_S else 0
        if zero_len > 50 or n_ev >= max_events:
            status = CHATTER
            break
        t = t + ev_tau
        c = ev_clear[reg, ev_i]
        if c >= nc:  # a friction element: stuck, or sliding from now on
            reg = trans[reg, ev_i]
            if ft.fside[reg, c - nc] == 0:
                pending = c - nc  # at rest: stick or reverse, decided at the segment's top
                continue
            if n_fr >= fcap:
                status = FULL
                break
            fr_t[n_fr] = t
            fr_reg[n_fr] = reg
            n_fr += 1
            continue
        if n_ev >= cap:
            status = FULL
            break
        v = 0.0
        for k in range(n):
            v += gmat[c, k] * omega[k]
        ev_t[n_ev] = t
        ev_fn[n_ev] = ev_i
        ev_reg[n_ev] = reg
        ev_vel[n_ev] = v
        n_ev += 1
        reg = trans[reg, ev_i]
    for k in range(n):
        x_end[k] = theta[k]
        x_end[n + k] = omega[k]
    info[0] = n_ev
    info[1] = k_out
    info[2] = reg
    info[3] = t
    info[4] = n_steps
    info[5] = n_fr
    info[6] = zero_len
    info[7] = pending + 1
    info[8] = reg if at_fault < 0 else at_fault
    return status


@numba.njit(cache=True)
def run_peaks(
    tables: ExactTables,
    theta0: np.ndarray, omega0: np.ndarray, reg0: int, breaks: np.ndarray,
    torques: np.ndarray, t_out: np.ndarray, dt_out: float, duration: float, max_events: int,
    ev_t: np.ndarray, ev_fn: np.ndarray, ev_reg: np.ndarray, ev_vel: np.ndarray,
    x_end: np.ndarray, info: np.ndarray, out_c: np.ndarray, out_d: np.ndarray,
    peaks: np.ndarray,
) -> int:
    """:func:`run_kernel` (events into ev_*, info as there; its samples on ``t_out`` are
    discarded) with the peak |y| over the whole run of each linear output
    ``y = out_c[k] @ x + out_d[k] @ dx/dt`` (x = [theta; omega], out_c, out_d (k, 2n)) in
    ``peaks`` (k,), found from the closed form of every segment as the run goes
    (:func:`twin.solvers.exact.peaks.output_peaks`). Returns run_kernel's status (peaks only
    complete when OK)."""
    n = theta0.size
    nr = tables.valid.size
    ft = FrictionTables(np.zeros((nr, 0, 3 * n)), np.zeros((nr, 0)),
                        np.zeros((nr, 0, 3), dtype=np.int64), np.zeros((nr, 0), dtype=np.int64),
                        np.zeros(0))
    for k in range(peaks.size):
        peaks[k] = 0.0
    full = np.zeros(INFO_SIZE)
    status = run_loop(tables, ft, theta0, omega0, reg0, breaks, torques, t_out, dt_out,
                      duration, max_events, np.empty((n, 0)), np.empty((n, 0)),
                      ev_t, ev_fn, ev_reg, ev_vel, np.empty(1), np.empty(1, dtype=np.int64),
                      x_end, full, out_c, out_d, peaks)
    for k in range(5):
        info[k] = full[k]
    return status


PEAKS_DIGEST = "kernel.peaks-digest"  # beside numba's index: the peaks.py compiled in


def refresh_peaks_cache() -> None:
    """Flush this module's numba cache if peaks.py changed since it was compiled: run_loop
    compiles peaks.py's search into itself, and numba keys the cache on this file only."""
    refresh_stale_cache((run_loop, run_kernel, run_peaks), Path(_peaks_module.__file__),
                        PEAKS_DIGEST)


refresh_peaks_cache()
