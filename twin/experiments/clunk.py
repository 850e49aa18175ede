"""The driving clunk event on the reduced AT powertrain (paper sections 5.5-5.7), with variants.

Equations: the at-powertrain system (``twin.powertrain.reduced``) with the torque vector of eq. 20,

* turbine: ``T_m(theta_1', eta(t)) + pulsations(theta_1) - D_t``, where the turbine drag
  ``D_t = d_1 (theta_1' - mean speed)``: its ``d_1 theta_1'`` part sits in C as a diagonal term
  (so the modal damping of table 3 is the damping of the simulated system) and ``d_1`` times the
  mean turbine speed is an input. The mean speed is the rigid-body speed referred to the turbine,
  ``n_T n_F theta_10'`` (the vehicle's speed carried back through the gears), so the drag acts on
  the elastic motion only and vanishes on steady driving;
* hubs: ``-T_b(t) / 2`` each (eq. 19);
* tyre/vehicle: ``-(T_grad(x(theta_10)) + D_v)`` with the hill position from the tyre angle.

Integration, and why this way. The inputs depend on time and on the state (engine speed, crank
angle, tyre angle), while the exact piecewise-linear solver (``twin.solvers.exact.solver``) takes
piecewise-constant torques. The torques are therefore held over short steps (default 0.2 ms,
evaluated at each step's midpoint, a second-order hold; the 9th engine order at about 300 Hz gets 16
steps per period) and the state-dependent parts are found by waveform relaxation, window by window
(0.1 s): the first pass of a window evaluates them on a rigid-body prediction (one scalar ODE for
the whole run, shifted onto the window's actual start state), every further pass on the trajectory
of the previous exact run, until the held torques change by less than ``tol_nm`` (1e-3 N m; about
four passes per window, the feedback runs through the engine speed, the crank phase of the
pulsations and the slow vehicle states). Windows keep the relaxation short where the gears rattle,
when the trajectory is most sensitive to the crank phase. Each pass is one exact run from the
window's start state (one ExactSolver, its regimes factorised once): every lash crossing located by
certified root finding, no time-step error in the linear dynamics. A stiff scipy integration with
the inputs evaluated continuously and a 0.1 ms maximum step (the paper's ode15s-style setting,
:func:`reference_run`, via ``Inputs.torque_fn`` of ``twin.solvers.integrate``) agrees to 20 us in
the impact times across the brake release (tested) but is about 200x slower (``bench/at_clunk.py``).

Initial conditions (eq. 21-24): rigid-body acceleration from the equivalent inertia, the grounded
sub-structure's static deflection under it, lash offsets so both meshes start loaded on the drive
flank, speeds ``220 psi``.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from twin.errors import ExperimentError
from twin.model.system import System
from twin.powertrain import driving as drv
from twin.powertrain.reduced import (
    build_powertrain,
    drag_for_first_mode_damping,
    load_powertrain_params,
    rigid_body_mode,
)
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import Inputs, SimulationResult, output_grid, solve

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Variant:
    """One study of paper 5.7: brake on/off, first-mode damping, pulsation scale."""

    name: str
    description: str
    brake: bool = True
    first_mode_damping: float | None = None  # None: the file's turbine drag (8.2 %)
    pulsation_scale: float = 1.0
    load_scaled_pulsation: bool = True  # False: the paper's constant amplitudes


VARIANTS: dict[str, Variant] = {
    "baseline": Variant("baseline", "throttle lift, brake tap and hold, 8.2 % first-mode damping"),
    "no-brake": Variant("no-brake", "engine transient alone (no brake)", brake=False),
    "low-damping": Variant("low-damping", "turbine drag reduced to 2.5 % first-mode damping",
                           first_mode_damping=0.025),
    "pulsation-x2": Variant("pulsation-x2", "engine pulsations doubled", pulsation_scale=2.0),
    "pulsation-x0.5": Variant("pulsation-x0.5", "engine pulsations halved", pulsation_scale=0.5),
    "constant-pulsation": Variant("constant-pulsation",
                                  "pulsation amplitudes fixed whatever the load (the paper's form)",
                                  load_scaled_pulsation=False),
}


@dataclass(frozen=True)
class ClunkSetup:
    """A ready-to-run driving event: the system, its inputs and the initial state."""

    variant: Variant
    system: System
    event: drv.DrivingEvent
    theta0_rad: FloatArray  # (n_dof,)
    omega0_rad_per_s: FloatArray  # (n_dof,)
    state0: tuple[int, ...]
    equivalent_inertia_kgm2: float
    turbine_accel0_rad_per_s2: float


@dataclass(frozen=True)
class ClunkResult:
    """One driving-event run.

    Attributes
    ----------
    sim : the exact solver's result (t_s (n,), theta (10, n), gaps (2, n), impacts, events)
    inputs : name -> (n,) on sim.t_s: throttle, engine_mean_torque_nm, engine_torque_nm,
        brake_torque_nm,
        gradient_torque_nm, position_m, mean_turbine_speed_rad_per_s
    passes : exact runs of the relaxation; change_nm: largest change of the held torques in the
        last pass
    wall_s : wall time of the whole run (prediction, all passes, input evaluation)
    """

    setup: ClunkSetup
    sim: SimulationResult
    inputs: dict[str, FloatArray]
    passes: int
    change_nm: float
    wall_s: float
    step_s: float

    def impacts_in(self, element: str, t0_s: float, t1_s: float) -> list[float]:
        """Impact times of one clearance within [t0, t1)."""
        return [i.t_s for i in self.sim.impacts if i.element == element and t0_s <= i.t_s < t1_s]

    def bursts(self, element: str, t0_s: float = 0.0, t1_s: float = math.inf,
               gap_s: float = 5e-3) -> list[tuple[float, float, int]]:
        """Impacts grouped into bursts (a rattle of re-contacts within ``gap_s`` of each other).

        Returns (first impact, last impact, number of impacts) per burst, in time order.
        """
        out: list[tuple[float, float, int]] = []
        for t in self.impacts_in(element, t0_s, t1_s):
            if out and t - out[-1][1] <= gap_s:
                out[-1] = (out[-1][0], t, out[-1][2] + 1)
            else:
                out.append((t, t, 1))
        return out

    def separations_in(self, element: str, t0_s: float, t1_s: float) -> list[float]:
        return [e.t_s for e in self.sim.events
                if e.element == element and e.kind == "separation" and t0_s <= e.t_s < t1_s]


def event_for(variant: Variant, base: drv.DrivingEvent | None = None) -> drv.DrivingEvent:
    ev = base or drv.DrivingEvent()
    return replace(
        ev,
        brake=replace(ev.brake, enabled=variant.brake),
        pulsation=replace(
            ev.pulsation, scale=variant.pulsation_scale,
            reference_torque_nm=(ev.pulsation.reference_torque_nm
                                 if variant.load_scaled_pulsation else None)),
    )


def setup(
    variant: str | Variant = "baseline",
    params_path: Path | None = None,
    *,
    event: drv.DrivingEvent | None = None,
) -> ClunkSetup:
    """Build the system (second gear) and the initial conditions of one variant."""
    if isinstance(variant, str):
        try:
            variant = VARIANTS[variant]
        except KeyError:
            raise ExperimentError(
                f"at-clunk: unknown variant {variant!r}; known: {', '.join(VARIANTS)}"
            ) from None
    params = load_powertrain_params(params_path)
    drag = None
    if variant.first_mode_damping is not None:
        drag = drag_for_first_mode_damping(params, variant.first_mode_damping)
    system = build_powertrain(params, gear=2, turbine_drag_nms_per_rad=drag)
    ev = event_for(variant, event)
    theta0, omega0, state0, i_eqv, acc0 = initial_conditions(system, ev)
    return ClunkSetup(variant, system, ev, theta0, omega0, state0, i_eqv, acc0)


def initial_conditions(
    system: System, ev: drv.DrivingEvent
) -> tuple[FloatArray, FloatArray, tuple[int, int], float, float]:
    """Eq. 21-24: (theta0 (n,), omega0 (n,), contact state, I_eqv, turbine acceleration)."""
    n = system.n_dof
    psi = rigid_body_mode(system)
    j = np.diag(system.inertia_kgm2)
    i_eqv = float(np.sum(j * psi**2))
    v = system.require_vehicle()
    r = v.tyre_radius_m
    w0 = ev.initial_turbine_speed_rad_per_s
    # mean engine torque: the pulsations average out over the rigid-body time scale
    t_eng0 = float(drv.engine_mean_torque_nm(w0, drv.throttle(0.0, ev.throttle), ev.engine))
    x0 = drv.hill_position(0.0, r, ev.hill)
    t_grad0 = float(drv.gradient_torque_nm(x0, r, v.vehicle_mass_kg, v.g_m_per_s2, ev.hill))
    acc1 = (t_eng0 - psi[-1] / psi[0] * (t_grad0 + ev.drag_torque_nm)) / i_eqv
    # The grounded sub-structure a (theta_10 = 0) deflects statically under the inertia loads of
    # the rigid acceleration; solving it with both meshes closed on the drive flank includes the
    # lash offsets of eq. 23-24 (the eq. 12 offset torques on the right side).
    state = (1, 1)
    k = system.contact_stiffness(state)
    rhs = -j * psi * acc1 + system.contact_offset_torque(state)
    rhs[0] += t_eng0
    theta = np.zeros(n)
    theta[:-1] = np.linalg.solve(k[:-1, :-1], rhs[:-1])
    omega = w0 * psi
    return theta, omega, state, i_eqv, acc1


@dataclass
class _Inputs:
    """Input evaluation for one setup (the state-dependent parts from given trajectories)."""

    s: ClunkSetup
    n_ratio: float = field(init=False)
    d1: float = field(init=False)

    def __post_init__(self) -> None:
        v = self.s.system.require_vehicle()
        self.n_ratio = v.trans_ratio * v.fd_ratio
        self.d1 = v.turbine_drag_nms_per_rad

    def parts(self, t: FloatArray, th1: FloatArray, om1: FloatArray, th10: FloatArray,
              om10: FloatArray) -> dict[str, FloatArray]:
        ev, sys_ = self.s.event, self.s.system
        v = sys_.require_vehicle()
        r = v.tyre_radius_m
        eta = drv.throttle(t, ev.throttle)
        x = drv.hill_position(th10, r, ev.hill)
        mean = drv.engine_mean_torque_nm(om1, eta, ev.engine)
        return {
            "throttle": eta,
            "engine_mean_torque_nm": mean,
            "engine_torque_nm": mean + drv.engine_pulsation_nm(th1, ev.pulsation, mean),
            "brake_torque_nm": drv.brake_torque(t, ev.brake),
            "gradient_torque_nm": drv.gradient_torque_nm(
                x, r, v.vehicle_mass_kg, v.g_m_per_s2, ev.hill),
            "position_m": x,
            "mean_turbine_speed_rad_per_s": self.n_ratio * om10,
        }

    def torque(self, parts: dict[str, FloatArray]) -> FloatArray:
        """Generalised torque rows, shape (n_dof, n)."""
        m = parts["throttle"].size
        sys_ = self.s.system
        out = np.zeros((sys_.n_dof, m))
        out[0] = parts["engine_torque_nm"] + self.d1 * parts["mean_turbine_speed_rad_per_s"]
        for d in sys_.require_vehicle().brake_dofs:
            out[int(d)] = -0.5 * parts["brake_torque_nm"]
        out[-1] = -(parts["gradient_torque_nm"] + self.s.event.drag_torque_nm)
        return out


def _rigid_prediction(s: ClunkSetup, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Turbine angle and speed at times t (n,) of the rigid powertrain (mean engine torque only)."""
    ev, sys_ = s.event, s.system
    psi = rigid_body_mode(sys_)
    v = sys_.require_vehicle()
    r, m_v, g = v.tyre_radius_m, v.vehicle_mass_kg, v.g_m_per_s2

    def rhs(tt: float, y: FloatArray) -> FloatArray:
        eta = drv.throttle(tt, ev.throttle)
        x = drv.hill_position(y[0] * psi[-1], r, ev.hill)
        t_load = drv.gradient_torque_nm(x, r, m_v, g, ev.hill) + ev.drag_torque_nm
        tq = (drv.engine_mean_torque_nm(y[1], eta, ev.engine) - psi[-1] * t_load
              - 0.5 * (psi[7] + psi[8]) * drv.brake_torque(tt, ev.brake))
        return np.array([y[1], float(tq) / s.equivalent_inertia_kgm2])

    cuts = sorted({0.0, ev.brake.t_tap_s, ev.brake.t_release_s, ev.brake.t_hold_s,
                   ev.throttle.t_start_s, float(t[-1])})
    cuts = [c for c in cuts if 0.0 <= c <= float(t[-1])]
    th = np.empty_like(t)
    om = np.empty_like(t)
    y = np.array([s.theta0_rad[0], s.omega0_rad_per_s[0]])
    for a, b in itertools.pairwise(cuts):
        last = b == cuts[-1]
        sel = (t >= a) & ((t <= b) if last else (t < b))
        sol = solve_ivp(rhs, (a, b), y, t_eval=t[sel], rtol=1e-9, atol=1e-9, max_step=0.05)
        th[sel], om[sel] = sol.y[0], sol.y[1]
        end = solve_ivp(rhs, (a, b), y, rtol=1e-9, atol=1e-9, max_step=0.05)
        y = end.y[:, -1]
    return th, om


def run(
    s: ClunkSetup | str = "baseline",
    *,
    step_s: float = 2e-4,
    window_s: float = 0.1,
    tol_nm: float = 1e-3,
    max_passes: int = 12,
    duration_s: float | None = None,
    progress: Callable[[int], None] | None = None,
) -> ClunkResult:
    """Simulate the driving event (see module doc); outputs every ``step_s``.

    The relaxation runs window by window (``window_s``): each window starts from the converged
    end state of the previous one, so a rattling stretch (sensitive to the crank phase) never
    has to converge over the whole run. ``progress`` is told the hold steps of each window once
    it has converged (``duration_s / step_s`` in all).
    """
    wall0 = time.perf_counter()
    st = setup(s) if isinstance(s, str) else s
    duration = st.event.duration_s if duration_s is None else float(duration_s)
    if not (duration > 0 and math.isfinite(duration)):
        raise ExperimentError(f"at-clunk: duration_s = {duration} must be positive and finite")
    if not 0 < step_s <= 1e-3:
        raise ExperimentError(f"at-clunk: step_s = {step_s} must be in (0, 1 ms]")
    n_steps = round(duration / step_s)
    per_window = max(1, round(window_s / step_s))
    if abs(n_steps * step_s - duration) > 1e-9:
        raise ExperimentError(f"at-clunk: duration {duration} s is not a multiple of {step_s} s")
    src = _Inputs(st)
    psi = rigid_body_mode(st.system)
    system = st.system
    exact = ExactSolver(system)
    t_mid_all = (np.arange(n_steps) + 0.5) * step_s
    pred_th, pred_om = _rigid_prediction(st, np.asarray(t_mid_all, dtype=float))
    theta, omega, cstate = st.theta0_rad, st.omega0_rad_per_s, st.state0
    pieces: list[SimulationResult] = []
    starts: list[float] = []
    passes, worst = 0, 0.0
    for k0 in range(0, n_steps, per_window):
        k1 = min(k0 + per_window, n_steps)
        m = k1 - k0
        t0 = k0 * step_s
        win = m * step_s
        sched = np.arange(m, dtype=float) * step_s
        t_out = output_grid(win, 0.5 * step_s)
        mid = slice(1, 2 * m, 2)
        tm = t0 + t_out[mid]
        # first guess: the rigid prediction, shifted onto this window's actual start state
        d_th = theta[0] - float(np.interp(t0, t_mid_all, pred_th))
        d_om = omega[0] - float(np.interp(t0, t_mid_all, pred_om))
        g_th = pred_th[k0:k1] + d_th + d_om * (tm - t0)
        g_om = pred_om[k0:k1] + d_om
        g10 = theta[-1] + (g_th - theta[0]) * psi[-1]
        torque = src.torque(src.parts(tm, g_th, g_om, g10, g_om * psi[-1])).T
        for _ in range(max_passes):
            sim = solve(system, Inputs(theta, omega, sched, torque, cstate), solver="exact",
                        duration_s=win, t_eval_s=t_out, exact_solver=exact)
            passes += 1
            th, om = sim.theta_rad[:, mid], sim.omega_rad_per_s[:, mid]
            new = src.torque(src.parts(tm, th[0], om[0], th[-1], om[-1])).T
            change = float(np.abs(new - torque).max())
            torque = new
            if change < tol_nm:
                break
        else:
            raise ExperimentError(
                f"at-clunk: input relaxation did not settle in {max_passes} passes in the "
                f"window from {t0:.3f} s (held torques still change by {change:.3g} N m)"
            )
        worst = max(worst, change)
        if progress is not None:
            progress(m)
        pieces.append(sim)
        starts.append(t0)
        theta, omega = sim.theta_rad[:, -1].copy(), sim.omega_rad_per_s[:, -1].copy()
        cstate = tuple(int(v) for v in sim.states[-1])
    out = _joined(pieces, starts)
    parts = src.parts(out.t_s, out.theta_rad[0], out.omega_rad_per_s[0], out.theta_rad[-1],
                      out.omega_rad_per_s[-1])
    return ClunkResult(st, out, parts, passes, worst, time.perf_counter() - wall0, step_s)


def _joined(pieces: list[SimulationResult], starts: list[float]) -> SimulationResult:
    """One result from consecutive windows (each sampled at half steps; keep every other)."""
    keep = [slice(0, -1, 2)] * (len(pieces) - 1) + [slice(0, None, 2)]
    first = pieces[0]
    cat = np.concatenate
    events = tuple(replace(e, t_s=e.t_s + t0) for p, t0 in zip(pieces, starts, strict=True)
                   for e in p.events)
    impacts = tuple(replace(i, t_s=i.t_s + t0) for p, t0 in zip(pieces, starts, strict=True)
                    for i in p.impacts)
    state_t = [0.0]
    states = [first.states[0]]
    for p, t0 in zip(pieces, starts, strict=True):
        for tt, row in zip(p.state_t_s[1:], p.states[1:], strict=True):
            state_t.append(float(tt) + t0)
            states.append(row)
    return replace(
        first,
        t_s=cat([p.t_s[k] + t0 for p, k, t0 in zip(pieces, keep, starts, strict=True)]),
        theta_rad=cat([p.theta_rad[:, k] for p, k in zip(pieces, keep, strict=True)], axis=1),
        omega_rad_per_s=cat([p.omega_rad_per_s[:, k] for p, k in zip(pieces, keep, strict=True)],
                            axis=1),
        gaps_m=cat([p.gaps_m[:, k] for p, k in zip(pieces, keep, strict=True)], axis=1),
        channels={c: cat([p.channels[c][k] for p, k in zip(pieces, keep, strict=True)])
                  for c in first.channels},
        state_t_s=np.array(state_t),
        states=np.array(states, dtype=np.int64).reshape(len(states), first.states.shape[1]),
        events=events,
        impacts=impacts,
        solve_wall_s=float(sum(p.solve_wall_s for p in pieces)),
    )


def torque_function(s: ClunkSetup) -> Callable[[float, FloatArray, FloatArray], FloatArray]:
    """Continuous inputs as a function of (t, theta (n,), omega (n,)) -> torque (n,)."""
    src = _Inputs(s)

    def fn(t: float, th: FloatArray, om: FloatArray) -> FloatArray:
        a = np.array([t])
        parts = src.parts(a, th[:1], om[:1], th[-1:], om[-1:])
        return src.torque(parts)[:, 0]

    return fn


def reference_run(
    s: ClunkSetup,
    t_start_s: float,
    theta_rad: FloatArray,
    omega_rad_per_s: FloatArray,
    duration_s: float,
    *,
    dt_s: float = 2e-4,
    rtol: float = 1e-8,
    max_step_s: float = 1e-4,
) -> SimulationResult:
    """Radau with the continuous inputs from a given state at ``t_start_s`` (times relative).

    An independent check of the held-input exact run (and the naive stiff approach the benchmark
    times): state-dependent inputs evaluated at every stage, each lash crossing a located event.
    """
    fn = torque_function(s)

    def shifted(t: float, th: FloatArray, om: FloatArray) -> FloatArray:
        return fn(t + t_start_s, th, om)

    n = s.system.n_dof
    inp = Inputs(np.asarray(theta_rad, dtype=float), np.asarray(omega_rad_per_s, dtype=float),
                 np.array([0.0]), np.zeros((1, n)), None, torque_fn=shifted)
    breaks = [b - t_start_s for b in (s.event.brake.t_tap_s, s.event.brake.t_release_s,
                                      s.event.brake.t_hold_s) if 0 < b - t_start_s < duration_s]
    if breaks:  # the brake torque jumps: restart the integration there
        inp = replace(inp, schedule_t_s=np.array([0.0, *breaks]),
                      schedule_torque_nm=np.zeros((1 + len(breaks), n)))
    return solve(s.system, inp, solver="radau", duration_s=duration_s, dt_s=dt_s,
                 max_step_s=max_step_s, rtol=rtol, atol=1e-12)
