"""Exact piecewise-linear solver: modal solution per contact regime, certified event location.

In a contact regime (each clearance open or closed on one flank) the equations are linear with
constant coefficients, and the inputs are piecewise constant, so the motion between two events is
known in closed form. Per regime this module caches (``Regime``):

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

Regimes also carry the optional physics: a closed clearance with contact damping separates
where its force reaches zero (a linear function of the state) into a *lifted* state (+-2: open
dynamics while x is still beyond the flank; re-contact when the force turns positive again, open
once x passes the flank); a friction element is sliding (+-1: a constant torque of the regime,
watched for its velocity reaching zero) or stuck (0: a constraint, the regime solved in reduced
coordinates, watched for its holding torque reaching +-F_s). At a velocity zero both loops decide
stick or reverse from the holding torque the stuck regime would need; at every segment start they
release stuck elements whose limit is exceeded (the worst first).

Two implementations of the run loop: with numba installed the whole loop runs compiled
(:mod:`twin.solvers.exact.kernel`, regimes tabulated by :func:`twin.solvers.exact.regime.tabulate`;
uncertain intervals are crossed by safe steps instead of subdivision; with friction elements the
tables are allocated for every state and filled as a run first enters a regime, the kernel
returning to Python to have it built), otherwise the numpy loop of
:mod:`twin.solvers.exact.numpy_loop`. Both locate the same events; ``ExactSolver(system,
backend=...)`` picks one explicitly.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.errors import SolverError
from twin.model.system import System
from twin.solvers.exact.numpy_loop import _uniform_step, run_numpy
from twin.solvers.exact.regime import (
    ExactTables,
    FrictionTables,
    Regime,
    allocate_tables,
    fill_regime,
    no_friction_tables,
    stiction_limit,
    tabulate,
)

FloatArray = NDArray[np.float64]
State = tuple[int, ...]

_PRECOMPUTE_MAX_CLEARANCES = 5  # 3**5 = 243 regimes at most
# With friction elements the compiled loop's tables hold every state but are filled as the run
# enters them (few are visited); these bound their number and memory (~48 kB per regime on the
# 10-DOF rig, ~35 MB for 729; 3**8 regimes of the 12-DOF rig with splines, tyre kinks and two
# rollers ~610 MB). The tables are views of one zero block (regime.allocate_tables), which the
# OS maps lazily: only the pages of the regimes a run enters become resident.
_LAZY_MAX_REGIMES = 3**8
_LAZY_MAX_BYTES = 768 * 2**20


def _table_bytes(n_states: int, n: int, emax: int) -> int:
    """About the memory of allocate_tables's arrays for n_states regimes (hmax = 2n), in bytes:
    the float tables, then the int16 nonzero columns and int64 counts of the polynomial maps."""
    h = 2 * n
    per = 2 * h + 4 * n * h + 6 * n * h + 18 * n * n + 4 * emax * h + 18 * emax * n + 4 * emax + n
    sparse = 2 * (18 * n * n + 18 * emax * n) + 8 * (6 * n + 6 * emax)
    return (8 * per + sparse) * n_states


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
    """Arrays of one exact run; :mod:`twin.solvers.integrate` wraps them into a SimulationResult.

    ``friction_t_s`` (m,) and ``friction_states`` (m, n_friction) are the friction elements'
    timeline (+1/-1 sliding, 0 stuck from that time on); empty without friction elements or
    from a solver that regularises friction.
    """

    theta_rad: FloatArray  # (n_dof, n)
    omega_rad_per_s: FloatArray  # (n_dof, n)
    state_t_s: FloatArray  # (k,)
    states: NDArray[np.int64]  # (k, n_clearance)
    events: tuple[RawEvent, ...]
    wall_s: float
    friction_t_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    friction_states: NDArray[np.int64] = field(
        default_factory=lambda: np.zeros((0, 0), dtype=np.int64))


class ExactSolver:
    """Exact piecewise-linear solver for one System; reuse it to keep the regime cache.

    Parameters
    ----------
    system : the assembled model (clearances with or without contact damping, friction
        elements).
    backend : "auto" (compiled loop when numba is installed and the regimes are tabulated, i.e.
        at most 5 clearances without friction elements, at most 3**8 regimes with them; else
        numpy), "numba" (error if unavailable) or "numpy".

    A regime is the contact state of every clearance followed by the state of every friction
    element (+1/-1 sliding, 0 stuck); ``run`` takes and reports the clearances' part.
    """

    def __init__(self, system: System, backend: str = "auto") -> None:
        if backend not in ("auto", "numba", "numpy"):
            raise SolverError(f"exact solver backend {backend!r}: expected auto, numba or numpy")
        self.system = system
        self._cache: dict[State, Regime] = {}
        self._failed: dict[State, SolverError] = {}
        self._states: list[State] = []
        self._n_clear = len(system.clearances)
        sides = [(0, 1, -1, 2, -2) if c.contact_damping_ns_per_m > 0.0 else (0, 1, -1)
                 for c in system.clearances]
        lazy = bool(system.frictions)
        if lazy:
            sides += [(0, 1, -1)] * len(system.frictions)
        n_states = math.prod(len(s) for s in sides)
        tabled = (n_states <= _LAZY_MAX_REGIMES
                  and _table_bytes(n_states, system.n_dof, 2 * len(sides)) <= _LAZY_MAX_BYTES
                  if lazy else len(system.clearances) <= _PRECOMPUTE_MAX_CLEARANCES)
        if tabled:
            self._states = list(itertools.product(*sides))
        if tabled and not lazy:
            # Few states: factor all of them now, so a run pays only for integration.
            for st in self._states:
                try:
                    self._cache[st] = Regime(system, st)
                except SolverError as exc:
                    self._failed[st] = exc
        self._g = np.array([c.gap_vector(system.n_dof) for c in system.clearances]).reshape(
            len(system.clearances), system.n_dof
        )
        self._kernel: Any = None
        self._tables: ExactTables | None = None  # only with the compiled kernel
        self._ftables: FrictionTables | None = None
        self._index = {st: r for r, st in enumerate(self._states)}
        # each regime's contact (and friction) sides, one row per regime of the tables
        self._sides = np.array(self._states, dtype=np.int64).reshape(len(self._states),
                                                                      len(sides))
        self.last_safe_steps = 0  # diagnostics of the compiled path: safe steps of the last run
        self._event_capacity = 1024  # first guess of the compiled path; grows (rerun) if short
        if backend != "numpy" and self._states:
            kernel = _load_kernel()
            if kernel is None and backend == "numba":
                raise SolverError("exact solver backend 'numba': numba is not installed")
            if kernel is not None:
                self._kernel = kernel
                n = system.n_dof
                limits = [stiction_limit(f) for f in system.frictions]
                if lazy:  # regimes are built (and tabulated) when a run first needs them
                    self._tables, self._ftables = allocate_tables(
                        self._states, n, 2 * n, 2 * len(sides), len(system.clearances), limits)
                    self._tables.gmat[:] = self._g
                else:
                    self._tables = tabulate(
                        self._states, [self._cache.get(st) for st in self._states], self._g)
                    self._ftables = no_friction_tables(len(self._states), n)
        elif backend == "numba":
            raise SolverError(
                f"exact solver backend 'numba': {system.name} has more than "
                f"{_PRECOMPUTE_MAX_CLEARANCES} clearances, or friction elements and more than "
                f"{_LAZY_MAX_REGIMES} regimes or {_LAZY_MAX_BYTES >> 20} MB of regime tables "
                "(regimes are not tabulated; use backend numpy)"
            )

    @property
    def backend(self) -> str:
        """'numba' (compiled loop) or 'numpy' (pure Python/numpy loop)."""
        return "numpy" if self._kernel is None else "numba"

    def regime(self, state: State) -> Regime:
        reg = self._cache.get(state)
        if reg is None:
            if state in self._failed:
                raise self._failed[state]
            reg = self._cache[state] = Regime(self.system, state)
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
        state = self._full_state(state0, omega0)
        if self._kernel is not None and state in self._index:
            return self._run_compiled(theta0, omega0, state, schedule_t_s, schedule_torque_nm,
                                      t_out, duration_s, max_events)
        return self._run_numpy(theta0, omega0, state, schedule_t_s, schedule_torque_nm,
                               t_out, duration_s, max_events)

    def _full_state(self, state0: State, omega0: FloatArray) -> State:
        """state0 with the friction elements' part: given, or sliding where moving, else stuck
        (the run then releases what the load breaks loose)."""
        n = self.system.n_dof
        state = tuple(int(s) for s in state0)
        if len(state) == self._n_clear and self.system.frictions:
            state += tuple(int(np.sign(f.row(n) @ omega0)) for f in self.system.frictions)
        return state

    def _run_compiled(
        self,
        theta0: FloatArray,
        omega0: FloatArray,
        state: State,
        schedule_t_s: FloatArray,
        schedule_torque_nm: FloatArray,
        t_out: FloatArray,
        duration_s: float,
        max_events: int,
    ) -> RawResult:
        wall0 = time.perf_counter()
        kern, tables, ftables = self._kernel, self._tables, self._ftables
        assert kern is not None and tables is not None and ftables is not None
        n, nc = self.system.n_dof, self._n_clear
        t_out = np.ascontiguousarray(t_out, dtype=float)
        dt_out = _uniform_step(t_out)
        n_out = t_out.size
        theta_out = np.empty((n, n_out))
        omega_out = np.empty((n, n_out))
        breaks = np.array([*list(schedule_t_s[1:]), math.inf], dtype=float)
        torques = np.ascontiguousarray(schedule_torque_nm, dtype=float)
        cap = self._event_capacity
        fcap = cap if self.system.frictions else 1
        x_end = np.empty(2 * n)
        no_out, no_peaks = np.zeros((0, 2 * n)), np.zeros(0)  # the kernel's peaks mode: off
        while True:  # a run; again with larger buffers when they were too short
            ev_t = np.empty(cap)
            ev_fn = np.empty(cap, dtype=np.int64)
            ev_reg = np.empty(cap, dtype=np.int64)
            ev_vel = np.empty(cap)
            fr_t = np.empty(fcap)
            fr_reg = np.empty(fcap, dtype=np.int64)
            info = np.zeros(kern.INFO_SIZE)
            th, om, reg = np.array(theta0, dtype=float), np.array(omega0, dtype=float), \
                self._index[state]
            while True:  # resumed after building a regime the run entered
                status = kern.run_loop(
                    tables, ftables, th, om, reg, breaks, torques, t_out, dt_out,
                    float(duration_s), int(max_events), theta_out, omega_out, ev_t, ev_fn,
                    ev_reg, ev_vel, fr_t, fr_reg, x_end, info, no_out, no_out, no_peaks,
                )
                if status != kern.NEED:
                    break
                need = int(info[8])
                fill_regime(tables, ftables, need, self.regime(self._states[need]),
                            self._states, self._index)
                th, om, reg = x_end[:n].copy(), x_end[n:].copy(), int(info[2])
            if status != kern.FULL:
                break
            cap *= 4
            fcap *= 4
        n_ev, k_out, t_end = int(info[0]), int(info[1]), float(info[3])
        self.last_safe_steps = int(info[4])
        if status == kern.CHATTER:
            raise SolverError(
                f"{self.system.name}: contact chatter at t = {t_end:.9g} s "
                f"({n_ev} events); use a reference solver"
            )
        if status == kern.BAD_REGIME:
            raise self._failed[self._states[int(info[8])]]
        if status == kern.STUCK:  # never seen; the numpy path subdivides instead
            return self._run_numpy(theta0, omega0, state, schedule_t_s, schedule_torque_nm,
                                   t_out, duration_s, max_events)
        events: list[RawEvent] = []
        states = [state[:nc]]
        sts = self._states
        # only the events' rows of the tables (the whole of them is 3**8 x emax on big rigs)
        reg_e, fn_e = ev_reg[:n_ev], ev_fn[:n_ev]
        clear_e, trans_e = tables.ev_clear[reg_e, fn_e].tolist(), tables.trans[reg_e, fn_e].tolist()
        for tk, r, ci, tr, vk in zip(ev_t[:n_ev].tolist(), reg_e.tolist(), clear_e, trans_e,
                                     ev_vel[:n_ev].tolist(), strict=True):
            new = sts[tr]
            events.append(RawEvent(tk, ci, new[ci], sts[r][ci], vk))
            states.append(new[:nc])
        raw = _finish(theta_out, omega_out, k_out, x_end[:n], x_end[n:],
                      np.concatenate(([0.0], ev_t[:n_ev])), states, nc, tuple(events), wall0)
        nf = len(self.system.frictions)
        if not nf:
            return raw
        n_fr = int(info[5])
        return replace(raw, friction_t_s=fr_t[:n_fr].copy(),
                       friction_states=np.array([sts[r][nc:] for r in fr_reg[:n_fr].tolist()],
                                                dtype=np.int64).reshape(n_fr, nf))

    def _run_numpy(
        self,
        theta0: FloatArray,
        omega0: FloatArray,
        state0: State,
        schedule_t_s: FloatArray,
        schedule_torque_nm: FloatArray,
        t_out: FloatArray,
        duration_s: float,
        max_events: int,
    ) -> RawResult:
        wall0 = time.perf_counter()
        fric = self.system.frictions
        state = self._full_state(state0, omega0)
        r = run_numpy(self.regime, self._g, self.system.name, theta0, omega0, state,
                      schedule_t_s, schedule_torque_nm, t_out, duration_s, max_events,
                      self._n_clear, [stiction_limit(f) for f in fric])
        raw = _finish(r.theta_out, r.omega_out, r.k_out, r.theta_end, r.omega_end,
                      np.array(r.state_t), r.states, self._n_clear,
                      tuple(RawEvent(*e) for e in r.events), wall0)
        if not fric:
            return raw
        return replace(raw, friction_t_s=np.array(r.friction_t),
                       friction_states=np.array(r.friction_states, dtype=np.int64).reshape(
                           len(r.friction_t), len(fric)))


def _finish(theta_out: FloatArray, omega_out: FloatArray, k_out: int, theta_end: FloatArray,
            omega_end: FloatArray, state_t: FloatArray, states: list[State], n_clear: int,
            events: tuple[RawEvent, ...], wall0: float) -> RawResult:
    """Fill the samples at exactly t = duration with the end state; wrap up the run.

    Lifted states (+-2, contact damping) are reported as open: closed -> lifted is the
    separation, lifted -> closed an impact, lifted -> open no event at all.
    """
    if k_out < theta_out.shape[1]:
        theta_out[:, k_out:] = theta_end[:, None]
        omega_out[:, k_out:] = omega_end[:, None]
    if any(abs(e.new_side) == 2 for e in events):
        keep = [abs(e.old_side) != 2 or e.new_side != 0 for e in events]
        events = tuple(
            RawEvent(e.t_s, e.clearance, 0 if abs(e.new_side) == 2 else e.new_side,
                     0 if abs(e.old_side) == 2 else e.old_side, e.rel_velocity_m_per_s)
            for e, k in zip(events, keep, strict=True) if k)
        state_t = np.concatenate((state_t[:1], state_t[1:][np.array(keep, dtype=bool)]))
        states = [tuple(0 if abs(s) == 2 else s for s in st)
                  for st, k in zip(states, [True, *keep], strict=True) if k]
    return RawResult(theta_out, omega_out, state_t,
                     np.array(states, dtype=np.int64).reshape(len(states), n_clear), events,
                     time.perf_counter() - wall0)


def _load_kernel() -> Any:
    """The compiled kernel module, or None when numba is not installed."""
    try:  # lazy: numba compiles (or loads its cache) on import, and numba may be missing
        from twin.solvers.exact import kernel as exact_kernel
    except (ImportError, OSError):  # numba missing, or its llvmlite library unloadable
        return None
    return exact_kernel
