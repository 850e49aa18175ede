"""Exact piecewise-linear solver: modal solution per contact regime, certified event location.

In a contact regime (each clearance open or closed on one flank) the equations are linear with
constant coefficients, and the inputs are piecewise constant, so the motion between two events is
known in closed form. Per regime this module caches (``_Regime``):

* an I-orthonormal split of the coordinates into undamped rigid-body motions ``U`` (double
  integrators, solved as polynomials) and the rest ``W`` (which may still hold damped rigid-body
  motions with a zero eigenvalue);
* the eigendecomposition of the first-order matrix of the ``W`` part; one eigenvalue of each
  complex-conjugate pair is kept with weight 2, so every output is a real part of a short sum.

Between two events every coordinate is ``theta(tau) = Re(G exp(lambda tau)) + P0 + P1 tau +
P2 tau^2``. The watched event functions (contact compression while closed, distance to each flank
while open) have the same form. On every interval between output samples a function is certified
free of roots when a bound ``M`` on its second derivative (from the modal amplitudes) and its
values and slopes at both ends prove it stays positive; uncertain intervals are subdivided, and a
sign change is refined by safeguarded Newton on the exact solution. So no crossing is missed, also
two crossings inside one output step. Nothing here does I/O.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from twin.errors import SolverError
from twin.system import System

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
State = tuple[int, ...]

_NULL_RTOL = 1e-12  # relative size below which an eigenvalue of K (or C on null(K)) is zero
_MAX_COND = 1e11  # eigenvector condition number beyond which a regime is called defective
_TIME_TOL_S = 1e-14  # root location tolerance
_MIN_INTERVAL_S = 1e-13  # below this an uncertain interval is taken as a grazing touch, no event
_SPLIT = 8  # sub-intervals per refinement level
_CHUNK0, _CHUNK_MAX = 32, 4096  # output samples per chunk of one segment (doubling)


@dataclass(frozen=True)
class RawEvent:
    """A regime switch found by the solver (times in s, velocity in m/s)."""

    t_s: float
    clearance: int
    new_side: int  # side in contact after the event (0 = separation)
    old_side: int
    rel_velocity_m_per_s: float


@dataclass(frozen=True)
class RawResult:
    """Arrays of one exact run; :mod:`twin.solvers` wraps them into a SimulationResult."""

    theta_rad: FloatArray  # (n_dof, n)
    omega_rad_per_s: FloatArray  # (n_dof, n)
    state_t_s: FloatArray  # (k,)
    states: NDArray[np.int64]  # (k, n_clearance)
    events: tuple[RawEvent, ...]
    wall_s: float


class _Regime:
    """Cached linear algebra of one contact state."""

    def __init__(self, system: System, state: State) -> None:
        n = system.n_dof
        inertia = np.asarray(system.inertia_kgm2, dtype=float)
        damping = np.asarray(system.damping_nms_per_rad, dtype=float)
        stiff = system.contact_stiffness(state)
        self.state = state
        self.offset_torque = system.contact_offset_torque(state)
        try:
            w2, phi = scipy.linalg.eigh(stiff, inertia)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise SolverError(
                f"{system.name}: inertia matrix is not positive definite ({exc})"
            ) from exc
        null = np.abs(w2) <= _NULL_RTOL * max(float(np.abs(w2).max()), 1.0)
        phi0, phie = phi[:, null], phi[:, ~null]
        rigid = np.zeros((n, 0))
        damped_null = np.zeros((n, 0))
        if phi0.shape[1]:
            cn = phi0.T @ damping @ phi0
            cs, q = scipy.linalg.eigh(0.5 * (cn + cn.T))
            cscale = max(float(np.abs(phi.T @ damping @ phi).max()), 1e-300)
            und = cs <= _NULL_RTOL * cscale
            rigid, damped_null = phi0 @ q[:, und], phi0 @ q[:, ~und]
        w = np.hstack([damped_null, phie])
        m = w.shape[1]
        self.rigid = rigid  # (n, r), U^T I U = 1
        self.rigid_proj = rigid.T @ inertia  # (r, n)
        if m:
            kt = np.diag(np.concatenate([np.zeros(damped_null.shape[1]), w2[~null]]))
            ct = w.T @ damping @ w
            a = np.block([[np.zeros((m, m)), np.eye(m)], [-kt, -ct]])
            lam, vec = scipy.linalg.eig(a)
            cond = np.linalg.cond(vec)
            if not np.isfinite(cond) or cond > _MAX_COND:
                raise SolverError(
                    f"{system.name}: contact state {state} is not diagonalisable "
                    f"(eigenvector condition {cond:.3g}); use a reference solver (radau)"
                )
            vinv = np.linalg.inv(vec)
            nz = damped_null.shape[1]
            if nz:
                # Damped rigid-body motions have an exactly zero eigenvalue; make it exact.
                lam = lam.copy()
                lam[np.argsort(np.abs(lam))[:nz]] = 0.0
            keep = lam.imag >= 0.0
            weight = np.where(lam.imag > 0.0, 2.0, 1.0)[keep]
            self.lam = lam[keep]
            self.zero = self.lam == 0.0
            self.psi = (w @ vec[:m, :])[:, keep] * weight  # (n, h), theta = Re(psi @ eta)
            self.p_theta = (vinv[:, :m] @ w.T @ inertia)[keep]  # (h, n)
            self.p_omega = (vinv[:, m:] @ w.T @ inertia)[keep]
            self.p_input = (vinv[:, m:] @ w.T)[keep]
        else:
            self.lam = np.zeros(0, dtype=complex)
            self.zero = np.zeros(0, dtype=bool)
            self.psi = np.zeros((n, 0), dtype=complex)
            self.p_theta = np.zeros((0, n), dtype=complex)
            self.p_omega = np.zeros((0, n), dtype=complex)
            self.p_input = np.zeros((0, n), dtype=complex)
        # Watched functions, positive while the regime holds: rows sigma*g, constants kappa.
        rows, kappa, which, new_side = [], [], [], []
        for ci, (c, s) in enumerate(zip(system.clearances, state, strict=True)):
            g = c.gap_vector(n)
            half = 0.5 * c.lash_m
            if s != 0:  # compression s*x - lash/2 >= 0; zero force means separation
                rows.append(s * g)
                kappa.append(-half)
                which.append(ci)
                new_side.append(0)
            else:  # distance to each flank
                rows += [-g, g]
                kappa += [half, half]
                which += [ci, ci]
                new_side += [1, -1]
        self.ev_rows = np.array(rows).reshape(len(rows), n)
        self.ev_kappa = np.array(kappa, dtype=float)
        self.ev_clearance = which
        self.ev_new_side = new_side


class _Segment:
    """Closed-form motion from one state under one constant torque in one regime."""

    def __init__(
        self, reg: _Regime, theta: FloatArray, omega: FloatArray, torque: FloatArray
    ) -> None:
        self.lam = reg.lam
        lam = reg.lam
        eta0 = reg.p_theta @ theta + reg.p_omega @ omega
        beta = reg.p_input @ torque
        zero = reg.zero
        safe = np.where(zero, 1.0, lam)
        xi = np.where(zero, eta0, eta0 + beta / safe)
        c0 = np.where(zero, 0.0, -beta / safe)
        d = np.where(zero, beta, 0.0)
        self.g = reg.psi * xi  # (n, h)
        self.glam = self.g * lam
        u = reg.rigid
        q0 = reg.rigid_proj @ theta
        v0 = reg.rigid_proj @ omega
        acc = u.T @ torque
        self.p0 = (reg.psi @ c0).real + u @ q0
        self.p1 = (reg.psi @ d).real + u @ v0
        self.p2 = 0.5 * (u @ acc)
        rows = reg.ev_rows
        self.eg = rows @ self.g  # (e, h)
        self.eglam = self.eg * lam
        self.m2w = np.abs(self.eglam * lam)  # second-derivative weights
        self.ep0 = rows @ self.p0 + reg.ev_kappa
        self.ep1 = rows @ self.p1
        self.ep2 = rows @ self.p2
        self.lam_re = lam.real

    def state_at(self, tau: float) -> tuple[FloatArray, FloatArray]:
        e = np.exp(self.lam * tau)
        th = (self.g @ e).real + self.p0 + self.p1 * tau + self.p2 * tau * tau
        om = (self.glam @ e).real + self.p1 + 2.0 * self.p2 * tau
        return th, om

    def events_at(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, ComplexArray]:
        """Watched functions and slopes at times tau (e, k), and exp(lambda tau) (h, k)."""
        e = np.exp(np.multiply.outer(self.lam, tau))
        h = (self.eg @ e).real + self.ep0[:, None] + np.multiply.outer(self.ep1, tau)
        h += np.multiply.outer(self.ep2, tau * tau)
        hp = (self.eglam @ e).real + self.ep1[:, None] + np.multiply.outer(2.0 * self.ep2, tau)
        return h, hp, e

    def bound2(self, tau_left: FloatArray) -> FloatArray:
        """Upper bound of |h''| on intervals starting at tau_left, shape (e, k)."""
        decay = np.exp(np.multiply.outer(self.lam_re, tau_left))
        return self.m2w @ decay + 2.0 * np.abs(self.ep2)[:, None]

    def event_scalar(self, i: int, tau: float) -> tuple[float, float]:
        e = np.exp(self.lam * tau)
        h = float((self.eg[i] @ e).real) + self.ep0[i] + (self.ep1[i] + self.ep2[i] * tau) * tau
        hp = float((self.eglam[i] @ e).real) + self.ep1[i] + 2.0 * self.ep2[i] * tau
        return h, hp


def _certified(
    ha: FloatArray, hpa: FloatArray, hb: FloatArray, hpb: FloatArray, m2: FloatArray,
    length: FloatArray,
) -> FloatArray:
    """True where h stays positive on [a, b] given |h''| <= m2 (all arrays broadcast)."""
    m2 = np.maximum(m2, 1e-300)
    ha = np.maximum(ha, 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        s_left = (hpa + np.sqrt(hpa * hpa + 2.0 * m2 * ha)) / m2
        s_right = (-hpb + np.sqrt(hpb * hpb + 2.0 * m2 * np.maximum(hb, 0.0))) / m2
    ok: FloatArray = (hb > 0.0) & (s_left + s_right > length)
    return ok


def _newton_root(seg: _Segment, i: int, lo: float, hi: float) -> float:
    """Root of watched function i in [lo, hi] with h(lo) >= 0 > h(hi) (safeguarded Newton)."""
    tau = hi
    h, hp = seg.event_scalar(i, tau)
    for _ in range(100):
        if hi - lo <= _TIME_TOL_S:
            break
        step_ok = hp != 0.0
        cand = tau - h / hp if step_ok else 0.5 * (lo + hi)
        if not lo < cand < hi:
            cand = 0.5 * (lo + hi)
        h, hp = seg.event_scalar(i, cand)
        if h >= 0.0:
            lo = cand
        else:
            hi = cand
        if abs(cand - tau) <= _TIME_TOL_S:
            tau = cand
            break
        tau = cand
    return lo if h >= 0.0 else tau


def _first_event(
    seg: _Segment, nodes: FloatArray, h: FloatArray, hp: FloatArray
) -> tuple[float, int] | None:
    """Earliest root of any watched function on the node grid, or None (certified free)."""
    a, b = nodes[:-1], nodes[1:]
    ha, hpa, hb, hpb = h[:, :-1], hp[:, :-1], h[:, 1:], hp[:, 1:]
    while a.size:
        m2 = seg.bound2(a)
        length = b - a
        root = (ha >= 0.0) & (hb < 0.0)
        unsure = ~root & ~_certified(ha, hpa, hb, hpb, m2, length)
        unsure &= (length > _MIN_INTERVAL_S)[None, :]
        root_any, unsure_any = root.any(axis=0), unsure.any(axis=0)
        flagged = np.flatnonzero(root_any | unsure_any)
        if flagged.size == 0:
            return None
        k = int(flagged[0])
        if root_any[k] and not unsure_any[k]:
            best: tuple[float, int] | None = None
            for i in np.flatnonzero(root[:, k]):
                t = _newton_root(seg, int(i), float(a[k]), float(b[k]))
                if best is None or t < best[0]:
                    best = (t, int(i))
            return best
        # Subdivide every flagged interval up to the first root interval.
        later_roots = np.flatnonzero(root_any)
        stop = int(later_roots[0]) if later_roots.size else a.size - 1
        sel = flagged[flagged <= stop]
        frac = np.arange(_SPLIT + 1) / _SPLIT
        sub = a[sel, None] + (b[sel] - a[sel])[:, None] * frac[None, :]  # (s, SPLIT+1)
        inner = sub[:, 1:-1].ravel()
        hi_in, hpi_in, _ = seg.events_at(inner)
        ne = h.shape[0]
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


class ExactSolver:
    """Exact piecewise-linear solver for one System; reuse it to keep the regime cache.

    Parameters
    ----------
    system : the assembled model. Contact damping must be zero (see :func:`check_system`).
    """

    def __init__(self, system: System) -> None:
        check_system(system)
        self.system = system
        self._cache: dict[State, _Regime] = {}
        self._g = np.array([c.gap_vector(system.n_dof) for c in system.clearances]).reshape(
            len(system.clearances), system.n_dof
        )

    def regime(self, state: State) -> _Regime:
        reg = self._cache.get(state)
        if reg is None:
            reg = self._cache[state] = _Regime(self.system, state)
        return reg

    def run(
        self,
        theta0: FloatArray,
        omega0: FloatArray,
        state0: State,
        schedule_t_s: FloatArray,
        schedule_torque_nm: FloatArray,
        t_out: FloatArray,
        duration_s: float,
        max_events: int = 200_000,
    ) -> RawResult:
        """Integrate from t = 0 to duration_s, sampling at t_out (sorted, within [0, duration]).

        schedule_torque_nm[i] (n_dof,) acts on [schedule_t_s[i], schedule_t_s[i+1]).
        """
        wall0 = time.perf_counter()
        n = self.system.n_dof
        n_out = t_out.size
        theta_out = np.empty((n, n_out))
        omega_out = np.empty((n, n_out))
        theta = np.array(theta0, dtype=float)
        omega = np.array(omega0, dtype=float)
        state = tuple(int(s) for s in state0)
        t = 0.0
        k_out = 0  # next output sample to fill
        events: list[RawEvent] = []
        state_t = [0.0]
        states = [state]
        breaks = [*list(schedule_t_s[1:]), math.inf]
        k_sched = 0
        zero_len = 0
        while True:
            while breaks[k_sched] <= t:
                k_sched += 1
            t_in_end = min(breaks[k_sched], duration_s)
            reg = self.regime(state)
            seg = _Segment(reg, theta, omega, schedule_torque_nm[k_sched] + reg.offset_torque)
            span = t_in_end - t
            chunk = _CHUNK0
            tau_lo = 0.0
            event: tuple[float, int] | None = None
            last = t_in_end >= duration_s
            while True:
                cand = t_out[k_out : k_out + chunk] - t
                samp = cand[cand <= span] if last else cand[cand < span]
                more = samp.size == chunk and k_out + chunk < n_out
                tau_hi = float(samp[-1]) if more and samp[-1] < span else span
                nodes = np.concatenate(([tau_lo], samp[samp > tau_lo]))
                if tau_hi > nodes[-1]:
                    nodes = np.append(nodes, tau_hi)
                event = None
                if nodes.size > 1:
                    h, hp, _ = seg.events_at(nodes)
                    if tau_lo == 0.0:
                        h[:, 0] = np.maximum(h[:, 0], 0.0)
                    event = _first_event(seg, nodes, h, hp)
                if event is not None:
                    samp = samp[samp < event[0]]
                if samp.size:
                    es = np.exp(np.multiply.outer(seg.lam, samp))
                    sl = slice(k_out, k_out + samp.size)
                    theta_out[:, sl] = (
                        (seg.g @ es).real
                        + seg.p0[:, None]
                        + np.multiply.outer(seg.p1, samp)
                        + np.multiply.outer(seg.p2, samp * samp)
                    )
                    omega_out[:, sl] = (
                        (seg.glam @ es).real
                        + seg.p1[:, None]
                        + np.multiply.outer(2.0 * seg.p2, samp)
                    )
                    k_out += samp.size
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
                    f"{self.system.name}: contact chatter at t = {t:.9g} s "
                    f"({len(events)} events); use a reference solver"
                )
            t = t + tau_e
            ci = reg.ev_clearance[i_ev]
            new = list(state)
            old_side = new[ci]
            new[ci] = reg.ev_new_side[i_ev]
            state = tuple(new)
            events.append(
                RawEvent(t, ci, new[ci], old_side, float(self._g[ci] @ omega))
            )
            state_t.append(t)
            states.append(state)
        if k_out < n_out:  # samples at exactly t = duration
            theta_out[:, k_out:] = theta[:, None]
            omega_out[:, k_out:] = omega[:, None]
        return RawResult(
            theta_out,
            omega_out,
            np.array(state_t),
            np.array(states, dtype=np.int64).reshape(len(states), len(state0)),
            tuple(events),
            time.perf_counter() - wall0,
        )


def check_system(system: System) -> None:
    """Reject what the exact solver does not model (non-zero contact damping)."""
    for c in system.clearances:
        if c.contact_damping_ns_per_m != 0.0:
            raise SolverError(
                f"{system.name}: clearance {c.name!r} has contact damping "
                f"{c.contact_damping_ns_per_m} N s/m; the exact solver supports only 0 "
                "(use solver radau, bdf or lsoda)"
            )
