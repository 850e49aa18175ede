"""A sweep case's run on a coarse output grid, refined on a fine peak grid where the peaks are.

The event metrics (impacts, closing speeds, separations) come from the exact solver's event
list, which does not depend on the output grid: every crossing is located by certified root
finding between whatever samples are asked for (only where the search starts differs, so the
events agree to round-off, amplified by grazing re-contacts as between any two grids). Only the
peak metrics (peak twist per channel, peak pinion acceleration) read the samples. So a case
integrates once on a coarse grid (times of the fine grid ``0, dt, 2 dt, ...``), then re-runs
short windows on the peak grid ``k * peak_dt`` (20 us in a sweep), each restarted from the
exact state at the coarse sample before it (:func:`twin.solvers.exact.samples.sample_run`):

* the coarse intervals either side of the coarse maximum of each requested peak quantity, and
* for the pinion acceleration, the contact phase after each of the ``n_impact_windows``
  hardest impacts per clearance (to the clearance's next event, at most one coarse step): the
  spike of a sub-millisecond contact falls between coarse samples.

The returned :class:`~twin.solvers.integrate.SimulationResult` holds the coarse and the window
samples and the coarse run's events. A peak read from it is the peak-grid peak whenever that
maximum lies in a window, and can only be smaller otherwise (a maximum over a subset of the same
sample times, up to the restarts' round-off); ``tests/twin/sweep/test_sampling.py`` checks it
against a whole run on the peak grid.

Used only where that reasoning holds: the compiled exact kernel, no friction elements (their
stick/slip state is not part of a restart) and no contact damping (a lifted contact is reported
as open, and the contact energy is a trapezoid over the samples). Otherwise the case runs on the
fine grid as before.

Where it applies, :func:`kernel_metrics` goes further: one compiled call
(:func:`twin.solvers.exact.samples.peak_run`) returns the coarse run's events as arrays and the
exact peaks of the twist channels and the pinion acceleration (linear outputs of the state and
its derivative, maximised per segment from the closed form), so no window, no sample and no
Python event record is made; the metrics are computed from those arrays. Its peaks are the
continuous maxima: never below a grid's, above it by at most the grid's curvature error.
Nothing here does I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin.experiments.registry import ExperimentSetup
from twin.model.system import System
from twin.solvers import cache
from twin.solvers.exact.numpy_loop import _uniform_step
from twin.solvers.exact.samples import peak_run, sample_run
from twin.solvers.exact.solver import ExactSolver, RawResult
from twin.solvers.integrate import (
    SimulationResult,
    output_grid,
    result_from_raw,
    solve,
)
from twin.sweep.metrics import MetricContext, clunk_clearance, pinion_acceleration

FloatArray = NDArray[np.float64]


def coarse_applies(system: System, solver: ExactSolver) -> bool:
    """Whether a coarse run with refined windows gives the fine grid's metrics (module doc)."""
    return (solver.backend == "numba" and not system.frictions
            and all(c.contact_damping_ns_per_m == 0.0 for c in system.clearances))


def run_case(system: System, setup: ExperimentSetup, dt_s: float, coarse_dt_s: float | None,
             ctx: MetricContext, peak_dt_s: float | None = None, n_impact_windows: int = 4,
             metrics: tuple[str, ...] = ("peak_twist", "peak_pinion_acceleration")
             ) -> SimulationResult:
    """The case's result for the sweep metrics (see the module doc).

    ``dt_s`` : output grid of a plain run (``coarse_dt_s`` None or not above it: a plain
        :func:`solve` on ``dt_s``)
    ``coarse_dt_s`` : grid of the run that finds the events (a multiple of ``dt_s``)
    ``peak_dt_s`` : grid of the windows (default ``dt_s``)
    ``n_impact_windows`` : hardest impacts per clearance whose contact phase is refined
    ``metrics`` : the metrics to be read; windows only for the peaks among them (none for the
        event metrics alone)
    """
    if coarse_dt_s is None or coarse_dt_s <= dt_s:
        return solve(system, setup, dt_s=dt_s)
    solver, _ = cache.cached_solver(system)
    if not coarse_applies(system, solver):
        return solve(system, setup, dt_s=dt_s)
    inp = setup.to_inputs()
    assert inp.state0 is not None
    duration = setup.duration_s
    coarse_t = _coarse_grid(duration, dt_s, coarse_dt_s)
    raw = solver.run(inp.theta0_rad, inp.omega0_rad_per_s, inp.state0, inp.schedule_t_s,
                     inp.schedule_torque_nm, coarse_t, duration)
    peak = dt_s if peak_dt_s is None else peak_dt_s
    twist, pinion = "peak_twist" in metrics, "peak_pinion_acceleration" in metrics
    spans = (_spans(system, _bare(system, coarse_t, raw), raw, ctx, n_impact_windows, peak,
                    duration, twist, pinion) if twist or pinion else [])
    th, om, ts = [raw.theta_rad], [raw.omega_rad_per_s], [coarse_t]
    for t_win in _runs(spans, 0.0, duration):
        a = int(np.searchsorted(coarse_t, t_win[0], side="right")) - 1  # restart sample
        t_a = float(coarse_t[a])
        k = int(np.searchsorted(raw.state_t_s, t_a, side="right")) - 1
        state = tuple(int(s) for s in raw.states[max(k, 0)])
        sched = int(np.searchsorted(inp.schedule_t_s, t_a, side="right")) - 1
        st = np.maximum(inp.schedule_t_s[sched:] - t_a, 0.0)
        t_rel = np.maximum(t_win - t_a, 0.0)
        args = (raw.theta_rad[:, a], raw.omega_rad_per_s[:, a], state, st,
                inp.schedule_torque_nm[sched:])
        got = sample_run(solver, *args, t_rel, peak if t_rel.size > 1 else 0.0,
                         float(t_rel[-1]))
        if got is None:
            w = solver.run(*args, t_rel, float(t_rel[-1]))
            got = (w.theta_rad, w.omega_rad_per_s)
        th.append(got[0])
        om.append(got[1])
        ts.append(t_win)
    t_u, first = np.unique(np.concatenate(ts), return_index=True)  # coarse samples first
    merged = RawResult(np.concatenate(th, axis=1)[:, first], np.concatenate(om, axis=1)[:, first],
                       raw.state_t_s, raw.states, raw.events, raw.wall_s)
    return result_from_raw(system, "exact", t_u, merged)


def _coarse_grid(duration_s: float, dt_s: float, coarse_dt_s: float) -> FloatArray:
    """Every m-th time of the fine grid and its last one (m = coarse_dt_s / dt_s)."""
    fine = output_grid(duration_s, dt_s)
    m = max(1, round(coarse_dt_s / dt_s))
    idx = np.arange(0, fine.size, m)
    if idx[-1] != fine.size - 1:
        idx = np.append(idx, fine.size - 1)
    out: FloatArray = fine[idx]
    return out


# Metrics kernel_metrics computes from the kernel's arrays (contact_energy: exactly 0 where it
# applies, as there is no contact damping); the others need the SimulationResult.
KERNEL_METRICS = ("impacts", "peak_closing_speed", "first_separation", "peak_twist",
                  "peak_pinion_acceleration", "contact_energy")


@dataclass(frozen=True)
class _PeakPlan:
    """What :func:`kernel_metrics` derives from the model and the grid alone (memoised)."""

    solver: ExactSolver | None  # None: the kernel path does not apply to this model
    t: FloatArray  # the coarse grid guiding the event search
    dt_out_s: float
    out_c: FloatArray  # (k, 2 n_dof) output rows: twist channels, then the pinion acceleration
    out_d: FloatArray
    n_twist: int
    pinion: bool
    counts: NDArray[np.bool_]  # per clearance: its impacts are counted
    clunk: int  # index of the clunk clearance


_PLANS: cache.BoundedMemo[tuple[object, ...], _PeakPlan] = cache.BoundedMemo(16)


def _plan(system: System, duration_s: float, dt_s: float, coarse_dt_s: float,
          ctx: MetricContext, twist_wanted: bool, pinion_wanted: bool) -> _PeakPlan:
    key = (cache.system_key(system), duration_s, dt_s, coarse_dt_s, ctx.pinion_dof,
           ctx.clunk_clearance, twist_wanted, pinion_wanted)
    return _PLANS.get_or_make(key, lambda: _make_plan(system, duration_s, dt_s, coarse_dt_s, ctx,
                                                      twist_wanted, pinion_wanted))


def _make_plan(system: System, duration_s: float, dt_s: float, coarse_dt_s: float,
               ctx: MetricContext, twist_wanted: bool, pinion_wanted: bool) -> _PeakPlan:
    solver, _ = cache.cached_solver(system)
    n = system.n_dof
    # the requested peaks' output rows: twist channels, then the pinion acceleration (the time
    # derivative of its speed)
    twist = system.channels if twist_wanted else ()
    pinion = ctx.pinion_dof in system.dof_names and pinion_wanted
    out_c = np.zeros((len(twist) + pinion, 2 * n))
    out_d = np.zeros_like(out_c)
    for k, ch in enumerate(twist):
        np.add.at(out_c[k], list(ch.dofs), ch.coefficients)
    if pinion:
        out_d[-1, n + system.dof(ctx.pinion_dof)] = 1.0
    t = _coarse_grid(duration_s, dt_s, coarse_dt_s)
    names = [c.name for c in system.clearances]
    plan = _PeakPlan(
        solver if coarse_applies(system, solver) else None, t, _uniform_step(t), out_c, out_d,
        len(twist), pinion, np.array([c.counts_impacts for c in system.clearances], dtype=bool),
        names.index(clunk_clearance(system, ctx.clunk_clearance)))
    return plan


def kernel_metrics(system: System, setup: ExperimentSetup, dt_s: float,
                   coarse_dt_s: float | None, ctx: MetricContext, metrics: tuple[str, ...]
                   ) -> dict[str, tuple[float, ...]] | None:
    """The values of ``metrics`` (all in :data:`KERNEL_METRICS`) from one compiled call (module
    doc), keyed by metric name; None where that path does not apply (the caller then uses
    :func:`run_case`)."""
    if coarse_dt_s is None or coarse_dt_s <= dt_s or not set(metrics) <= set(KERNEL_METRICS):
        return None
    plan = _plan(system, setup.duration_s, dt_s, coarse_dt_s, ctx, "peak_twist" in metrics,
                 "peak_pinion_acceleration" in metrics)
    if plan.solver is None:
        return None
    got = peak_run(plan.solver, setup.theta0_rad, setup.omega0_rad_per_s, setup.state0,
                   setup.schedule_t_s, setup.schedule_torque_nm, plan.t, plan.dt_out_s,
                   setup.duration_s, plan.out_c, plan.out_d)
    if got is None:
        return None
    hit = (got.event_new_side != 0) & plan.counts[got.event_clearance]
    speed = np.abs(got.event_rel_velocity_m_per_s[hit])
    sep = got.event_t_s[(got.event_new_side == 0) & (got.event_clearance == plan.clunk)]
    values = {
        "impacts": (float(np.count_nonzero(speed >= ctx.threshold_m_per_s)),),
        "peak_closing_speed": (float(speed.max()) if speed.size else 0.0,),
        "first_separation": (1.0, float(sep[0])) if sep.size else (0.0, float("nan")),
        "peak_twist": tuple(float(p) for p in got.peaks[:plan.n_twist]),
        "peak_pinion_acceleration": (float(got.peaks[-1]) if plan.pinion else float("nan"),),
        "contact_energy": (0.0,),
    }
    return {m: values[m] for m in metrics}


def _bare(system: System, t: FloatArray, raw: RawResult) -> SimulationResult:
    """The samples of a run without its events (what the window choice reads)."""
    g = np.array([c.gap_vector(system.n_dof) for c in system.clearances]).reshape(
        len(system.clearances), system.n_dof)
    return SimulationResult(
        "exact", t, raw.theta_rad, raw.omega_rad_per_s, system.dof_names,
        tuple(c.name for c in system.clearances), g @ raw.theta_rad, raw.state_t_s, raw.states,
        (), (), {c.name: c.evaluate(raw.theta_rad) for c in system.channels})


Span = tuple[float, float, float]  # from, to (s), sample step (s)


def _spans(system: System, r: SimulationResult, raw: RawResult, ctx: MetricContext,
           n_impacts: int, peak_dt_s: float, duration_s: float, twist: bool, pinion: bool
           ) -> list[Span]:
    """Where to sample on the peak grid: the coarse intervals either side of each coarse
    maximum and the contact phase after the hardest impacts of each clearance."""
    t = r.t_s
    last = t.size - 1
    centres = ({int(np.argmax(np.abs(r.channels[c.name]))) for c in system.channels}
               if twist else set())
    acc = pinion_acceleration(r, ctx) if pinion else None
    if acc is not None and acc.size:
        centres.add(int(np.argmax(np.abs(acc))))
    spans = [(float(t[max(k - 1, 0)]), float(t[min(k + 1, last)]), peak_dt_s) for k in centres]
    step = float(t[1] - t[0]) if t.size > 1 else duration_s
    for c in range(len(system.clearances) if pinion else 0):  # spikes of the acceleration
        own = [e for e in raw.events if e.clearance == c]
        hits = sorted((i for i, e in enumerate(own) if e.new_side != 0),
                      key=lambda i: -abs(own[i].rel_velocity_m_per_s))[:n_impacts]
        for i in hits:  # the contact phase: up to the clearance's next event, at most a step
            end = own[i + 1].t_s if i + 1 < len(own) else duration_s
            spans.append((own[i].t_s, min(end, own[i].t_s + step, duration_s), peak_dt_s))
    return sorted(spans)


def _runs(spans: list[Span], gap_s: float, duration_s: float) -> list[FloatArray]:
    """Sample times of each restarted run: spans closer than ``gap_s`` share one run, sampled
    uniformly from its first to its last time (one kernel call integrating through the gap
    costs less than a call of its own, and a uniform grid is sampled by recursion, not exp)."""
    groups: list[Span] = []
    for a, b, h in spans:
        if groups and a <= groups[-1][1] + gap_s and h == groups[-1][2]:
            groups[-1] = (groups[-1][0], max(groups[-1][1], b), h)
        else:
            groups.append((a, b, h))
    out = []
    for a, b, h in groups:
        t = np.arange(np.ceil(a / h - 1e-9), np.floor(b / h + 1e-9) + 1) * h
        t = np.minimum(np.maximum(t, 0.0), duration_s)
        if t.size:
            out.append(t)
    return out
