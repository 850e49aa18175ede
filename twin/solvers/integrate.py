"""Time integration of a :class:`~twin.model.system.System` under piecewise-constant torques.

Public entry point :func:`solve`; solvers are registered by name in :data:`SOLVERS`:

* ``exact`` -- the exact piecewise-linear solver of :mod:`twin.solvers.exact.solver` (closed-form
  motion per contact regime, every lash crossing located by certified root finding);
* ``radau``, ``bdf``, ``lsoda`` -- reference solvers through :func:`scipy.integrate.solve_ivp`
  with ``max_step`` (default 1e-4 s as in the paper). Their right-hand side is an independent
  implementation of the contact law of ``twin.model.system`` (including contact damping, clipped so
  that it never pulls the flanks together); each lash crossing x = +-lash/2 is a terminal event
  and the integration restarts there with the new side, so impacts are located to the solver's
  tolerance and the force law never flips on rounding noise at a crossing.

Conventions of the result: ``gaps_m[c]`` is the relative displacement x = a_i theta_i +
a_j theta_j of clearance c, i.e. the flank of side +1 is touched at x = +lash/2 and the flank of
side -1 at x = -lash/2 (|x| < lash/2: open). An impact is an open -> closed transition on side s;
its ``rel_velocity_m_per_s`` is dx/dt at that instant (so s * v > 0). Separations are kept in
``events`` and in the contact-state timeline.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from twin.errors import SolverError
from twin.model.system import Impact, System
from twin.solvers import cache
from twin.solvers.exact.solver import ExactSolver, RawEvent, RawResult
from twin.solvers.friction_law import FrictionLaw, friction_jacobian

FloatArray = NDArray[np.float64]
State = tuple[int, ...]
TorqueFn = Callable[[float, FloatArray, FloatArray], FloatArray]


@dataclass(frozen=True)
class Inputs:
    """Initial state and piecewise-constant torques for one run.

    Parameters
    ----------
    theta0_rad, omega0_rad_per_s : shape (n_dof,)
    schedule_t_s : shape (k,), increasing, first entry 0: torque i acts from schedule_t_s[i]
    schedule_torque_nm : shape (k, n_dof)
    state0 : initial contact state (one entry per clearance); None = from the geometry of theta0
    torque_fn : optional state-dependent torque ``f(t, theta (n_dof,), omega (n_dof,)) -> (n_dof,)``
        added to the schedule; only the scipy solvers take it (the exact solver needs
        piecewise-constant torques). The schedule's breaks still restart the integration, so a
        jump of ``torque_fn`` should fall on one.
    """

    theta0_rad: FloatArray
    omega0_rad_per_s: FloatArray
    schedule_t_s: FloatArray
    schedule_torque_nm: FloatArray
    state0: State | None = None
    torque_fn: TorqueFn | None = None


class SupportsInputs(Protocol):
    """Anything that can produce :class:`Inputs` (e.g. an ExperimentSetup)."""

    @property
    def duration_s(self) -> float: ...

    def to_inputs(self) -> Inputs: ...


@dataclass(frozen=True)
class ContactEvent:
    """Any contact-state change: kind ``impact`` (open -> side) or ``separation``."""

    t_s: float
    element: str
    kind: str
    side: int
    rel_velocity_m_per_s: float


@dataclass(frozen=True)
class SimulationResult:
    """Sampled response of one run (time on the last axis).

    Attributes
    ----------
    t_s : (n,)
    theta_rad, omega_rad_per_s : (n_dof, n)
    gaps_m : (n_clearance, n), relative displacement x of each clearance (see module doc)
    state_t_s : (k,) times of the contact-state timeline (first entry 0)
    states : (k, n_clearance) contact state from state_t_s[i] on (+1/-1 flank, 0 open)
    channels : name -> (n,) derived outputs (axle and output-shaft twists, rad)
    solve_wall_s : wall time of the integration itself; model assembly, the exact solver's
        one-off regime factorisation and interpreter start-up are excluded
    friction_names : the system's friction elements
    friction_t_s, friction_states : (m,), (m, n_friction) their timeline from the exact solver
        (+1/-1 sliding, 0 stuck from that time on); empty from the scipy solvers (regularised)
    kernel_load_s, factorisation_s : the exact solver's one-off costs paid by this call (loading
        the compiled kernel, first call in a process; factoring the regimes, on a cache miss of
        :mod:`twin.solvers.cache`); 0 when nothing was paid
    """

    solver: str
    t_s: FloatArray
    theta_rad: FloatArray
    omega_rad_per_s: FloatArray
    dof_names: tuple[str, ...]
    clearance_names: tuple[str, ...]
    gaps_m: FloatArray
    state_t_s: FloatArray
    states: NDArray[np.int64]
    impacts: tuple[Impact, ...]
    events: tuple[ContactEvent, ...]
    channels: dict[str, FloatArray] = field(default_factory=dict)
    solve_wall_s: float = 0.0
    friction_names: tuple[str, ...] = ()
    friction_t_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    friction_states: NDArray[np.int64] = field(
        default_factory=lambda: np.zeros((0, 0), dtype=np.int64))
    kernel_load_s: float = 0.0
    factorisation_s: float = 0.0

    def impacts_above(self, v_min_m_per_s: float) -> tuple[Impact, ...]:
        """Impacts closing faster than ``v_min_m_per_s`` (m/s at the contact radius): the ones
        that count as clunks, not the mm/s re-contacts of a settling contact."""
        return tuple(i for i in self.impacts if abs(i.rel_velocity_m_per_s) > v_min_m_per_s)

    def gap(self, name: str) -> FloatArray:
        try:
            return self.gaps_m[self.clearance_names.index(name)]
        except ValueError:
            raise SolverError(f"result has no clearance named {name!r}") from None


@dataclass(frozen=True)
class SolveOptions:
    """Options common to all solvers (solvers ignore what they do not use)."""

    duration_s: float
    t_eval_s: FloatArray
    max_step_s: float = 1e-4
    rtol: float = 1e-6
    atol: float = 1e-12
    friction_band_rad_per_s: float = 1e-4


_HYSTERESIS = 1e-9  # of the lash; far below any solver tolerance, far above rounding

SolverHook = Callable[[System, Inputs, SolveOptions], tuple[RawResult, str]]


def output_grid(duration_s: float, dt_s: float) -> FloatArray:
    """Uniform output times 0, dt, ... up to duration_s inclusive, shape (n,)."""
    n = n_output_samples(duration_s, dt_s)
    t: FloatArray = np.minimum(np.arange(n) * dt_s, duration_s)
    return t


def output_bytes(system: System, n_samples: int) -> int:
    """Bytes of a result's float64 arrays for n_samples output times: time, theta, omega,
    gaps and derived channels (measured: the peak memory of a run grows by this much)."""
    per_sample = 1 + 2 * system.n_dof + len(system.clearances) + len(system.channels)
    return 8 * per_sample * int(n_samples)


def n_output_samples(duration_s: float, dt_s: float) -> int:
    """Number of output times :func:`output_grid` gives (no allocation; inf/nan refused)."""
    if not (0.0 < duration_s < np.inf and 0.0 < dt_s < np.inf):
        raise SolverError(
            f"duration ({duration_s}) and output step ({dt_s}) must be positive and finite"
        )
    return int(np.floor(duration_s / dt_s + 1e-9)) + 1


def solve(
    system: System,
    inputs: Inputs | SupportsInputs,
    *,
    solver: str = "exact",
    duration_s: float | None = None,
    dt_s: float = 5e-4,
    t_eval_s: FloatArray | None = None,
    max_step_s: float = 1e-4,
    rtol: float = 1e-6,
    atol: float = 1e-12,
    exact_solver: ExactSolver | None = None,
    friction_band_rad_per_s: float = 1e-4,
    exact_backend: str = "auto",
) -> SimulationResult:
    """Simulate ``system`` from ``inputs`` with a registered solver.

    Parameters
    ----------
    inputs : Inputs, or an object with ``to_inputs()`` and ``duration_s`` (ExperimentSetup)
    duration_s : end time; defaults to the setup's own duration
    dt_s : output step (ignored when t_eval_s is given)
    t_eval_s : explicit output times, shape (n,), sorted, within [0, duration_s]
    max_step_s, rtol, atol : for the scipy solvers
    exact_solver : an ExactSolver already built for ``system`` (solver "exact" only); without
        one, solver "exact" takes it from the bounded cache of :mod:`twin.solvers.cache`, so
        repeated calls on the same model and parameters pay for the integration only
    friction_band_rad_per_s : velocity scale of the scipy solvers' regularised friction law
        (:class:`twin.solvers.friction_law.FrictionLaw`); the exact solver switches stick/slip
        exactly
    exact_backend : the loop of the cached exact solver: "auto", "numba" or "numpy"
        (:class:`~twin.solvers.exact.solver.ExactSolver`; they agree to rounding). "numpy"
        skips loading the compiled kernel, a one-off ~0.8 s that a single short run may not
        earn back
    """
    if solver not in SOLVERS:
        raise SolverError(f"unknown solver {solver!r}; choose from {', '.join(SOLVERS)}")
    if isinstance(inputs, Inputs):
        inp = inputs
        if duration_s is None:
            raise SolverError("duration_s is required when plain Inputs are given")
    else:
        inp = inputs.to_inputs()
        duration_s = inputs.duration_s if duration_s is None else duration_s
    if not 0.0 < duration_s < np.inf:
        raise SolverError(f"duration_s = {duration_s} must be positive and finite")
    check_tolerances(max_step_s, rtol, atol)
    inp = _checked(system, inp)
    if t_eval_s is None:
        t_eval = output_grid(duration_s, dt_s)
    else:
        t_eval = np.asarray(t_eval_s, dtype=float)
        if (t_eval.ndim != 1 or t_eval.size == 0 or not np.all(np.isfinite(t_eval))
                or np.any(np.diff(t_eval) < 0)):
            raise SolverError("t_eval_s must be a non-empty sorted 1-d array of finite times")
        if t_eval[0] < 0 or t_eval[-1] > duration_s:
            raise SolverError(f"t_eval_s must lie within [0, {duration_s}]")
    if not 0.0 < friction_band_rad_per_s < np.inf:
        raise SolverError(f"friction_band_rad_per_s = {friction_band_rad_per_s} must be positive")
    opts = SolveOptions(duration_s, t_eval, max_step_s, rtol, atol, friction_band_rad_per_s)
    if exact_solver is not None:
        if solver != "exact" or exact_solver.system is not system:
            raise SolverError("exact_solver is only for solver 'exact' on its own system")
        raw, name = _run_exact(exact_solver, inp, opts), "exact"
    elif solver == "exact":
        exact, timing = cache.cached_solver(system, exact_backend)
        raw = _run_exact(exact, inp, opts)
        return replace(result_from_raw(system, "exact", t_eval, raw),
                       kernel_load_s=timing.kernel_load_s,
                       factorisation_s=timing.factorisation_s)
    else:
        raw, name = SOLVERS[solver](system, inp, opts)
    return result_from_raw(system, name, t_eval, raw)


def check_tolerances(max_step_s: float, rtol: float, atol: float) -> None:
    """The scipy solvers' options must be finite and positive, rtol below 1 (SolverError)."""
    for name, value in (("max_step_s", max_step_s), ("rtol", rtol), ("atol", atol)):
        if not 0.0 < value < np.inf:
            raise SolverError(f"{name} = {value} must be a positive finite number")
    if not rtol < 1.0:
        raise SolverError(f"rtol = {rtol} must be below 1")


def initial_state(system: System, theta_rad: FloatArray) -> State:
    """Contact state implied by the geometry: side s where s*x > lash/2, else open."""
    out = []
    for c in system.clearances:
        x = float(c.displacement_m(theta_rad))
        out.append(1 if x > 0.5 * c.lash_m else -1 if x < -0.5 * c.lash_m else 0)
    return tuple(out)


def _checked(system: System, inp: Inputs) -> Inputs:
    n = system.n_dof
    th = np.asarray(inp.theta0_rad, dtype=float)
    om = np.asarray(inp.omega0_rad_per_s, dtype=float)
    ts = np.asarray(inp.schedule_t_s, dtype=float).reshape(-1)
    tq = np.asarray(inp.schedule_torque_nm, dtype=float)
    if th.shape != (n,) or om.shape != (n,):
        raise SolverError(f"{system.name}: initial state must have shape ({n},)")
    if tq.shape != (ts.size, n) or ts.size == 0 or ts[0] != 0.0 or np.any(np.diff(ts) <= 0):
        raise SolverError(
            f"{system.name}: torque schedule needs increasing times from 0 and one "
            f"torque row of length {n} per time"
        )
    state = initial_state(system, th) if inp.state0 is None else tuple(inp.state0)
    if len(state) != len(system.clearances) or any(s not in (-1, 0, 1) for s in state):
        raise SolverError(f"{system.name}: bad initial contact state {state}")
    return Inputs(th, om, ts, tq, state, inp.torque_fn)


def result_from_raw(system: System, solver: str, t: FloatArray, raw: RawResult) -> SimulationResult:
    """Wrap a solver's raw arrays (sampled at ``t``, shape (n,)) into a SimulationResult."""
    names = tuple(c.name for c in system.clearances)
    g = np.array([c.gap_vector(system.n_dof) for c in system.clearances]).reshape(
        len(names), system.n_dof
    )
    events = tuple(_event(names, e) for e in raw.events)
    kinks = system.stiffness_kinks
    impacts = tuple(
        Impact(e.t_s, e.element, e.side, e.rel_velocity_m_per_s)
        for e in events
        if e.kind == "impact" and e.element not in kinks
    )
    channels = {c.name: c.evaluate(raw.theta_rad) for c in system.channels}
    return SimulationResult(
        solver=solver,
        t_s=t,
        theta_rad=raw.theta_rad,
        omega_rad_per_s=raw.omega_rad_per_s,
        dof_names=system.dof_names,
        clearance_names=names,
        gaps_m=g @ raw.theta_rad,
        state_t_s=raw.state_t_s,
        states=raw.states,
        impacts=impacts,
        events=events,
        channels=channels,
        solve_wall_s=raw.wall_s,
        friction_names=tuple(f.name for f in system.frictions),
        friction_t_s=raw.friction_t_s,
        friction_states=raw.friction_states,
    )


def _event(names: tuple[str, ...], e: RawEvent) -> ContactEvent:
    if e.new_side != 0:
        return ContactEvent(e.t_s, names[e.clearance], "impact", e.new_side, e.rel_velocity_m_per_s)
    return ContactEvent(e.t_s, names[e.clearance], "separation", e.old_side, e.rel_velocity_m_per_s)


# --- solver hooks -------------------------------------------------------------------------


def _solve_exact(system: System, inp: Inputs, opts: SolveOptions) -> tuple[RawResult, str]:
    return _run_exact(cache.cached_solver(system)[0], inp, opts), "exact"


def _run_exact(solver: ExactSolver, inp: Inputs, opts: SolveOptions) -> RawResult:
    if inp.torque_fn is not None:
        raise SolverError(
            f"{solver.system.name}: the exact solver takes piecewise-constant torques only; hold "
            "the state-dependent inputs per step (twin.experiments.clunk) or use radau, bdf or "
            "lsoda"
        )
    assert inp.state0 is not None
    raw = solver.run(
        inp.theta0_rad,
        inp.omega0_rad_per_s,
        inp.state0,
        inp.schedule_t_s,
        inp.schedule_torque_nm,
        opts.t_eval_s,
        opts.duration_s,
    )
    return raw


class _Contact:
    """Memoryless contact law of twin.model.system, vectorised over the clearances."""

    def __init__(self, system: System) -> None:
        n = system.n_dof
        cl = system.clearances
        self.g = np.array([c.gap_vector(n) for c in cl]).reshape(len(cl), n)
        self.k = np.array([c.stiffness_n_per_m for c in cl])
        self.c = np.array([c.contact_damping_ns_per_m for c in cl])
        self.half = 0.5 * np.array([c.lash_m for c in cl])

    def force(
        self, theta: FloatArray, omega: FloatArray, zone: NDArray[np.int64] | None = None
    ) -> FloatArray:
        """Contact forces, shape (n_clearance,).

        ``zone`` (+1/-1/0 per clearance) is the side of the lash band the integrator is on; it
        is known exactly from the located crossings, so right at a crossing the force law does
        not flip on rounding noise. None: decide from the geometry of theta.
        """
        x = self.g @ theta
        v = self.g @ omega
        if zone is None:
            up, lo = x > self.half, x < -self.half
        else:
            up, lo = zone > 0, zone < 0
        f_up = np.maximum(self.k * (x - self.half) + self.c * v, 0.0)
        f_lo = np.minimum(self.k * (x + self.half) + self.c * v, 0.0)
        out: FloatArray = np.where(up, f_up, np.where(lo, f_lo, 0.0))
        return out


def _scipy_hook(method: str) -> SolverHook:
    def hook(system: System, inp: Inputs, opts: SolveOptions) -> tuple[RawResult, str]:
        return _solve_scipy(system, inp, opts, method), method.lower()

    return hook


def _solve_scipy(system: System, inp: Inputs, opts: SolveOptions, method: str) -> RawResult:
    # lazy: scipy.integrate costs ~0.7 s to import; the exact solver (the default) needs none
    from scipy.integrate import solve_ivp

    n = system.n_dof
    minv = np.linalg.inv(np.asarray(system.inertia_kgm2, dtype=float))
    damp = np.asarray(system.damping_nms_per_rad, dtype=float)
    stiff = np.asarray(system.stiffness_nm_per_rad, dtype=float)
    contact = _Contact(system)
    friction = FrictionLaw(system, opts.friction_band_rad_per_s) if system.frictions else None
    t_out = opts.t_eval_s
    theta_out = np.empty((n, t_out.size))
    omega_out = np.empty((n, t_out.size))
    assert inp.state0 is not None
    zone = list(inp.state0)
    y = np.concatenate([inp.theta0_rad, inp.omega0_rad_per_s])
    t = 0.0
    k_out = 0
    events: list[RawEvent] = []
    state_t, states = [0.0], [tuple(zone)]
    breaks = [*list(inp.schedule_t_s[1:]), np.inf]
    k_sched = 0
    jac_cache: dict[State, FloatArray] = {}
    wall0 = time.perf_counter()
    while t < opts.duration_s:
        while breaks[k_sched] <= t:
            k_sched += 1
        t_end = min(breaks[k_sched], opts.duration_s)
        torque = inp.schedule_torque_nm[k_sched]

        zone_arr = np.array(zone, dtype=np.int64)

        def rhs(
            tt: float, yy: FloatArray, torque: FloatArray = torque,
            zone_arr: NDArray[np.int64] = zone_arr, fn: TorqueFn | None = inp.torque_fn,
        ) -> FloatArray:
            th, om = yy[:n], yy[n:]
            f = contact.force(th, om, zone_arr)
            tq = torque if fn is None else torque + fn(tt, th, om)
            if friction is not None:
                tq = tq + friction.torque(om)
            acc = minv @ (tq - damp @ om - stiff @ th - contact.g.T @ f)
            return np.concatenate([om, acc])

        key = tuple(zone)
        if key not in jac_cache:
            kz = system.contact_stiffness(key)
            cz = damp + sum(
                (
                    contact.c[i] * np.outer(contact.g[i], contact.g[i])
                    for i, s in enumerate(key)
                    if s != 0
                ),
                np.zeros((n, n)),
            )
            jac_cache[key] = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ kz, -minv @ cz]])
        evs, ev_info = _events(contact, zone, n)
        last = t_end >= opts.duration_s
        sel = (t_out >= t) & ((t_out <= t_end) if last else (t_out < t_end))
        kw: dict[str, object] = {}
        if method != "RK45":
            jmat = jac_cache[key]
            if friction is None:
                kw["jac"] = lambda _t, _y, jmat=jmat: jmat  # LSODA needs a callable
            else:
                kw["jac"] = friction_jacobian(jmat, minv, friction)
        te = t_out[sel]
        extra = te.size == 0 or te[-1] != t_end
        if extra:
            te = np.append(te, t_end)
        sol = solve_ivp(
            rhs,
            (t, t_end),
            y,
            method=method,
            t_eval=te,
            events=evs,
            max_step=opts.max_step_s,
            rtol=opts.rtol,
            atol=opts.atol,
            **kw,
        )
        if sol.status < 0:
            raise SolverError(f"{system.name}: {method} failed at t = {t:.6g} s: {sol.message}")
        m = len(sol.t)  # a plain empty list when no t_eval point was reached
        ys = np.asarray(sol.y, dtype=float).reshape(2 * n, m)
        if sol.status == 0:
            y = np.array(ys[:, -1])
            if extra:
                m -= 1
        theta_out[:, k_out : k_out + m] = ys[:n, :m]
        omega_out[:, k_out : k_out + m] = ys[n:, :m]
        k_out += m
        if sol.status == 1:
            hit = [(float(te_[0]), i) for i, te_ in enumerate(sol.t_events) if te_.size]
            t_ev, i_ev = min(hit)
            y = np.array(sol.y_events[i_ev][0], dtype=float)
            ci, new_side = ev_info[i_ev]
            old = zone[ci]
            zone[ci] = new_side
            events.append(RawEvent(t_ev, ci, new_side, old, float(contact.g[ci] @ y[n:])))
            state_t.append(t_ev)
            states.append(tuple(zone))
            t = t_ev
        else:
            t = t_end
    wall = time.perf_counter() - wall0
    if k_out < t_out.size:
        theta_out[:, k_out:] = y[:n, None]
        omega_out[:, k_out:] = y[n:, None]
    return RawResult(
        theta_out,
        omega_out,
        np.array(state_t),
        np.array(states, dtype=np.int64).reshape(len(states), len(zone)),
        tuple(events),
        wall,
    )


def _events(
    contact: _Contact, zone: list[int], n: int
) -> tuple[list[Callable[[float, FloatArray], float]], list[tuple[int, int]]]:
    """Terminal crossing events for the current zones, with the zone each one leads to."""
    evs: list[Callable[[float, FloatArray], float]] = []
    info: list[tuple[int, int]] = []

    def make(ci: int, level: float, direction: int) -> Callable[[float, FloatArray], float]:
        g = contact.g[ci]
        # A restart sits exactly on the crossing just found (g = 0), and scipy's root finder
        # would return that same instant again when the motion turns back within the first
        # step (grazing): a crossing counts only once the flank is passed by a hair.
        offset = level + direction * _HYSTERESIS * 2.0 * float(contact.half[ci])

        def ev(_t: float, yy: FloatArray) -> float:
            return float(g @ yy[:n]) - offset

        ev.terminal = True  # type: ignore[attr-defined]
        ev.direction = direction  # type: ignore[attr-defined]
        return ev

    for ci, z in enumerate(zone):
        h = float(contact.half[ci])
        if z == 1:
            evs.append(make(ci, h, -1))
            info.append((ci, 0))
        elif z == -1:
            evs.append(make(ci, -h, 1))
            info.append((ci, 0))
        else:
            evs += [make(ci, h, 1), make(ci, -h, -1)]
            info += [(ci, 1), (ci, -1)]
    return evs, info


SOLVERS: dict[str, SolverHook] = {
    "exact": _solve_exact,
    "radau": _scipy_hook("Radau"),
    "bdf": _scipy_hook("BDF"),
    "lsoda": _scipy_hook("LSODA"),
}
