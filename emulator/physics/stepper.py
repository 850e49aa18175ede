"""Exact piecewise-affine integration of a :class:`~emulator.physics.driveline.Driveline`.

Why this scheme: inside one regime (contact sides, spring segments, stick/slide states fixed)
the network is the affine system ``z' = A z`` with the state z = (theta, omega, sin, cos, 1), so
``z(t + d) = expm(A d) z(t)`` is exact for any stiffness (the 1-2 kHz contact modes put no limit
on the step). What remains is finding the kinks. Time runs on an integer grid of quanta
``q = step_s / 2**depth``; the integrator takes steps of ``step_s`` and, when the state at a
step's end is not consistent with the regime it was taken in, retries with halves, quarters...
of aligned dyadic blocks, so every kink is found to within one quantum (``step_s = 1e-4``,
``depth = 12``: 24 ns) and only ``depth + 1`` matrix exponentials exist per regime (cached).
Stiction is a true constraint: a stuck coordinate keeps zero speed while the torque its
neighbours put on it stays within the stiction limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from daq.errors import ConfigError
from emulator.physics.driveline import Driveline, Regime

FloatArray = NDArray[np.float64]

#: give up when one step of step_s needs more kinks than this (a chattering law)
MAX_EVENTS_PER_STEP = 400


@dataclass(frozen=True)
class Phase:
    """Constant hub torque (and optional rocking torque ``hand_amp_nm * sin(w (t - t0))``)."""

    t0_s: float
    t1_s: float
    hub_torque_nm: float
    hand_amp_nm: float = 0.0
    hand_rad_per_s: float = 0.0


@dataclass(frozen=True)
class Impact:
    """A clearance closing: ``side`` +1 is the flank the masses load; speed converted to m/s."""

    t_s: float
    element: str
    side: int
    rel_velocity_m_per_s: float


@dataclass(frozen=True)
class Event:
    """Any regime change (contact closing or opening, a spring knee, stick or slide)."""

    t_s: float
    element: str
    before: int
    after: int


@dataclass
class Trajectory:
    """Knots of the exact solution; between knot k and k+1 the regime ``keys[k]`` holds."""

    t_s: FloatArray
    z: FloatArray  # (n_knots, n_state)
    keys: list[int]  # index into Stepper.matrices per interval
    impacts: list[Impact] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)


class Stepper:
    """Integrates one driveline through a sequence of load phases."""

    def __init__(self, driveline: Driveline, step_s: float = 1e-4, depth: int = 12) -> None:
        if not step_s > 0 or not 0 <= depth <= 20:
            raise ConfigError("stepper: step_s must be > 0 and depth in 0..20")
        self.dl = driveline
        self.step_s = step_s
        self.depth = depth
        self.q_s = step_s / 2**depth
        n = driveline.n_dof
        self._n = n
        cl = driveline.clearances
        self._gx = np.array([driveline.g(c.terms) for c in cl]).reshape(-1, n)
        sp = driveline.stiffening
        self._gs = np.array([driveline.g(s.terms) for s in sp]).reshape(-1, n)
        # monitor rows: clearance x, clearance xdot, spring x, friction omega
        ns = driveline.n_state
        q = np.zeros((2 * len(cl) + len(sp) + len(driveline.friction), ns))
        q[: len(cl), :n] = self._gx
        q[len(cl): 2 * len(cl), n: 2 * n] = self._gx
        q[2 * len(cl): 2 * len(cl) + len(sp), :n] = self._gs
        for i, f in enumerate(driveline.friction):
            q[2 * len(cl) + len(sp) + i, n + f.dof] = 1.0
        self._q = q
        self._cl = [(c.stiffness, c.damping, c.half) for c in cl]
        self._knee = [s.knee for s in sp]
        self._fs = [f.static_nm for f in driveline.friction]
        self._nc, self._ns, self._nf = len(cl), len(sp), len(driveline.friction)
        self.matrices: list[FloatArray] = []
        self._key: dict[tuple[int, Regime], int] = {}
        self._phi: dict[tuple[int, int], FloatArray] = {}
        self._phi_state: dict[int, list[FloatArray]] = {}
        self._hold: dict[int, FloatArray] = {}
        self._checks: dict[int, tuple[FloatArray, int, int]] = {}
        self._phases: list[Phase] = []

    # -- regime tables --------------------------------------------------------------------
    def _index(self, phase: int, regime: Regime) -> int:
        key = (phase, regime)
        idx = self._key.get(key)
        if idx is None:
            ph = self._phases[phase]
            a = self.dl.regime_matrix(regime, ph.hub_torque_nm,
                                      (ph.hand_amp_nm, ph.hand_rad_per_s))
            idx = len(self.matrices)
            self.matrices.append(a)
            self._key[key] = idx
            self._hold[idx] = self.dl.holding_torque_rows(regime, ph.hub_torque_nm,
                                                          ph.hand_amp_nm)
            self._checks[idx] = self._check_rows(regime, self._hold[idx])
        return idx

    def _check_rows(self, regime: Regime, hold: FloatArray) -> tuple[FloatArray, int, int]:
        """Affine rows R (m, n_state) whose signs say the regime still holds: the first ``na``
        must all be >= 0, then ``nb`` pairs (b1 rows, then b2 rows) need one of each pair >= 0.
        A fast test only: where it fails, :meth:`_wanted` decides (equalities, exact logic)."""
        n, ns = self._n, self.dl.n_state
        a_rows: list[FloatArray] = []
        b1: list[FloatArray] = []
        b2: list[FloatArray] = []

        def row(g: FloatArray | None = None, gd: FloatArray | None = None,
                const: float = 0.0) -> FloatArray:
            r = np.zeros(ns)
            if g is not None:
                r[:n] = g
            if gd is not None:
                r[n: 2 * n] = gd
            r[-1] = const
            return r

        nc, nsp = self._nc, self._ns
        for i, (k, c, h) in enumerate(self._cl):
            g = self._gx[i]
            side = regime[i]
            if side == 1:  # x - h >= 0 and k (x - h) + c xd >= 0
                a_rows += [row(g, None, -h), row(k * g, c * g, -k * h)]
            elif side == -1:  # -x - h >= 0 and -(k (x + h) + c xd) >= 0
                a_rows += [row(-g, None, -h), row(-k * g, -c * g, -k * h)]
            else:  # (h - x >= 0 or -f+ >= 0) and (x + h >= 0 or f- >= 0)
                b1 += [row(-g, None, h), row(g, None, h)]
                b2 += [row(-k * g, -c * g, k * h), row(k * g, c * g, k * h)]
        for i, knee in enumerate(self._knee):
            g = self._gs[i]
            seg = regime[nc + i]
            if seg == 0:
                a_rows += [row(-g, None, knee), row(g, None, knee)]
            else:
                a_rows.append(row(seg * g, None, -knee))
        for i, st in enumerate(regime[nc + nsp:]):
            if st:
                w = np.zeros(n)
                w[self.dl.friction[i].dof] = st
                a_rows.append(row(None, w))
            else:  # |hold| <= F_s
                fs = self._fs[i]
                a_rows += [-hold[i] + row(const=fs), hold[i] + row(const=fs)]
        rows = a_rows + b1 + b2
        mat = np.array(rows).reshape(len(rows), ns)
        return mat, len(a_rows), len(b1)

    def phi(self, idx: int, quanta: int) -> FloatArray:
        """``[expm(A d); Q expm(A d)]`` for a dyadic block d = quanta * q (cached): one product
        gives the new state and the monitored quantities. The exponential of the quantum is
        squared up, so a regime costs one small-norm expm and ``depth`` products."""
        key = (idx, quanta)
        m = self._phi.get(key)
        if m is None:
            base = self._phi_state.get(idx)
            if base is None:
                from scipy.linalg import expm  # lazy: scipy costs seconds to import in the VM

                base = [np.asarray(expm(self.matrices[idx] * self.q_s), dtype=float)]
                for _ in range(self.depth):
                    base.append(base[-1] @ base[-1])
                self._phi_state[idx] = base
            e = base[quanta.bit_length() - 1]
            m = np.vstack((e, self._q @ e, self._checks[idx][0] @ e))
            self._phi[key] = m
        return m

    # -- consistency ----------------------------------------------------------------------
    def _wanted(self, z: FloatArray, regime: Regime, idx: int,
                y: list[float] | None = None) -> Regime:
        """The regime the state z asks for, given the regime it was reached in (``y``: the
        monitored quantities ``Q z`` when already known)."""
        if y is None:
            y = (self._q @ z).tolist()
        nc, ns = self._nc, self._ns
        out: list[int] = []
        for i, (k, c, h) in enumerate(self._cl):
            x, xd = y[i], y[nc + i]
            if x > h and k * (x - h) + c * xd > 0.0:
                out.append(1)
            elif x < -h and k * (x + h) + c * xd < 0.0:
                out.append(-1)
            else:
                out.append(0)
        for i, knee in enumerate(self._knee):
            x = y[2 * nc + i]
            out.append(1 if x > knee else (-1 if x < -knee else 0))
        fr = regime[nc + ns:]
        hold: list[float] | None = None
        for i, st in enumerate(fr):
            w = y[2 * nc + ns + i]
            if st != 0:
                out.append(st if st * w >= 0.0 else 2)  # 2: speed crossed zero
            else:
                if hold is None:
                    hold = (self._hold[idx] @ z).tolist()
                out.append(0 if abs(hold[i]) <= self._fs[i] else 3)  # 3: breaks away
        return tuple(out)

    def _transition(self, z: FloatArray, phase: int, wanted: Regime) -> tuple[Regime, FloatArray]:
        """Resolve friction flags (2: stopped, 3: breaks away) into stick/slide; z updated."""
        nc, ns = self._nc, self._ns
        base = list(wanted)
        fr_flags = base[nc + ns:]
        if not any(f in (2, 3) for f in fr_flags):
            return tuple(base), z
        z = z.copy()
        n = self._n
        # the holding torque is evaluated with the new contact/segment states and every
        # flagged coordinate held still
        trial = tuple(base[: nc + ns] + [0 if f in (2, 3) else f for f in fr_flags])
        idx = self._index(phase, trial)
        for i, fl in enumerate(fr_flags):
            if fl in (2, 3):
                z[n + self.dl.friction[i].dof] = 0.0
        hold = self._hold[idx] @ z
        for i, fl in enumerate(fr_flags):
            if fl in (2, 3):
                t = float(hold[i])
                base[nc + ns + i] = 0 if abs(t) <= self._fs[i] else (1 if t > 0 else -1)
        return tuple(base), z

    # -- integration ----------------------------------------------------------------------
    def run(self, phases: Sequence[Phase], z0: FloatArray, regime0: Regime) -> Trajectory:
        """Integrate through ``phases`` (contiguous, in order) from state z0 in regime0."""
        self._phases = list(phases)
        self._key.clear()
        self.matrices.clear()
        self._phi.clear()
        self._phi_state.clear()
        self._hold.clear()
        self._checks.clear()
        ts: list[float] = []
        zs: list[FloatArray] = []
        keys: list[int] = []
        traj = Trajectory(np.empty(0), np.empty((0, self.dl.n_state)), keys)
        z = np.asarray(z0, dtype=float).copy()
        regime = tuple(regime0)
        top = 2**self.depth
        for p, ph in enumerate(self._phases):
            if p and not math.isclose(ph.t0_s, self._phases[p - 1].t1_s, abs_tol=1e-12):
                raise ConfigError("stepper: phases must be contiguous")
            total = round((ph.t1_s - ph.t0_s) / self.q_s)
            u = 0
            idx = self._index(p, regime)
            if ph.hand_amp_nm:  # the hand starts at sin = 0 (rest)
                z[2 * self._n], z[2 * self._n + 1] = 0.0, 1.0
            wanted = self._wanted(z, regime, idx)
            if wanted != regime:  # a phase start may already ask for a new regime
                regime, z = self._transition(z, p, wanted)
                idx = self._index(p, regime)
            events_in_step = 0
            while u < total:
                size = top
                while u % size or u + size > total:
                    size //= 2
                ts.append(ph.t0_s + u * self.q_s)
                zs.append(z)
                keys.append(idx)
                nz = self.dl.n_state
                nq = nz + len(self._q)
                _, na, nb = self._checks[idx]
                while True:
                    zy = self.phi(idx, size) @ z
                    z_try = zy[:nz]
                    v = zy[nq:].tolist()  # Python floats: cheaper than numpy reductions
                    ok = min(v[:na], default=0.0) >= 0.0 and all(
                        x >= 0.0 or y >= 0.0 for x, y in zip(v[na: na + nb], v[na + nb:],
                                                             strict=True))
                    if ok:
                        wanted = regime
                        break
                    wanted = self._wanted(z_try, regime, idx, zy[nz:nq].tolist())
                    if wanted == regime:
                        break
                    if size == 1:
                        break
                    size //= 2
                u += size
                z = z_try
                if u % top == 0:
                    events_in_step = 0
                if wanted != regime:
                    t_e = ph.t0_s + u * self.q_s
                    new, z = self._transition(z, p, wanted)
                    self._record(traj, t_e, regime, new, z)
                    regime = new
                    idx = self._index(p, regime)
                    events_in_step += 1
                    if events_in_step > MAX_EVENTS_PER_STEP:
                        raise ConfigError(f"plant: chattering regime changes at t = {t_e:.6f} s")
        ts.append(self._phases[-1].t1_s if self._phases else 0.0)
        zs.append(z)
        traj.t_s = np.array(ts)
        traj.z = np.array(zs)
        return traj

    def _record(self, traj: Trajectory, t_s: float, old: Regime, new: Regime,
                z: FloatArray) -> None:
        names = ([c.name for c in self.dl.clearances] + [s.name for s in self.dl.stiffening]
                 + [f.name for f in self.dl.friction])  # fmt: skip
        n = self._n
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            if a == b:
                continue
            traj.events.append(Event(t_s, names[i], a, b))
            if i < self._nc and a == 0 and b != 0:
                c = self.dl.clearances[i]
                xd = float(self._gx[i] @ z[n: 2 * n])
                traj.impacts.append(Impact(t_s, c.name, b, xd * c.terms.to_m))

    # -- dense output ---------------------------------------------------------------------
    def sample(self, traj: Trajectory, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """State z (n_state, m) and acceleration (n_dof, m) at times t_s (m,), exactly (one
        matrix exponential per distinct offset from a knot); constant before the first knot."""
        from scipy.linalg import expm  # lazy: see phi()

        t = np.asarray(t_s, dtype=float)
        n = self._n
        k = np.clip(np.searchsorted(traj.t_s, t, side="right") - 1, 0, len(traj.t_s) - 2)
        out = np.empty((self.dl.n_state, len(t)))
        acc = np.empty((n, len(t)))
        before = t < traj.t_s[0]
        delta = np.where(before, 0.0, t - traj.t_s[k])
        keys = np.array(traj.keys)[k]
        groups: dict[tuple[int, float], list[int]] = {}
        for j, (kk, dd) in enumerate(zip(keys.tolist(), np.round(delta, 13).tolist(),
                                         strict=True)):
            groups.setdefault((kk, dd), []).append(j)
        for (kk, dd), js in groups.items():
            sel = np.array(js)
            a = self.matrices[kk]
            m = np.eye(a.shape[0]) if dd == 0.0 else expm(a * dd)
            zz = m @ traj.z[k[sel]].T
            out[:, sel] = zz
            acc[:, sel] = (a @ zz)[n: 2 * n]
        if before.any():
            acc[:, before] = 0.0
        return out, acc
