"""A sweep case's run on a coarse output grid, refined on the fine grid where the peaks are.

The event metrics (impacts, closing speeds, separations) come from the exact solver's event
list, which does not depend on the output grid: every crossing is located by certified root
finding between whatever samples are asked for. Only the peak metrics (peak twist per channel,
peak pinion acceleration) read the samples. So a case integrates once on a coarse grid (every
``m``-th time of the fine grid ``0, dt, 2 dt, ...``), then re-integrates only short windows of
the fine grid, each restarted from the exact state at a coarse sample:

* around the coarse-grid maximum of each peak quantity (the coarse samples either side), and
* after each of the ``n_impact_windows`` hardest impacts (the coarse interval holding it and the
  next one): the acceleration spike of a short contact can fall between coarse samples.

The returned :class:`~twin.solvers.integrate.SimulationResult` holds the coarse samples and the
windows' fine samples (all of them times of the fine grid), and the coarse run's events. A peak
read from it is the fine-grid peak whenever the fine-grid maximum lies in a window, and can only
be smaller otherwise (a maximum over a subset of the same samples, up to the restarts' round-off).

Used only where that reasoning holds: the compiled exact kernel, no friction elements (their
stick/slip state is not part of a restart) and no contact damping (a lifted contact is reported
as open, and the contact energy is a trapezoid over the samples). Otherwise the case runs on the
fine grid as before. Nothing here does I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from twin.experiments.registry import ExperimentSetup
from twin.model.system import System
from twin.solvers import cache
from twin.solvers.exact.solver import ExactSolver, RawResult
from twin.solvers.integrate import SimulationResult, output_grid, result_from_raw, solve
from twin.sweep.metrics import MetricContext, pinion_acceleration

FloatArray = NDArray[np.float64]


def coarse_applies(system: System, solver: ExactSolver) -> bool:
    """Whether a coarse run with refined windows gives the fine grid's metrics (module doc)."""
    return (solver.backend == "numba" and not system.frictions
            and all(c.contact_damping_ns_per_m == 0.0 for c in system.clearances))


def run_case(system: System, setup: ExperimentSetup, dt_s: float, coarse_dt_s: float | None,
             ctx: MetricContext, n_impact_windows: int = 2) -> SimulationResult:
    """The case's result for the sweep metrics (fine grid ``dt_s``; see the module doc).

    ``coarse_dt_s`` None (or not above ``dt_s``): a plain :func:`solve` on the fine grid.
    """
    if coarse_dt_s is None or coarse_dt_s <= dt_s:
        return solve(system, setup, dt_s=dt_s)
    solver, _ = cache.cached_solver(system)
    if not coarse_applies(system, solver):
        return solve(system, setup, dt_s=dt_s)
    inp = setup.to_inputs()
    assert inp.state0 is not None
    duration = setup.duration_s
    fine = output_grid(duration, dt_s)
    m = max(1, round(coarse_dt_s / dt_s))
    idx = np.arange(0, fine.size, m)
    if idx[-1] != fine.size - 1:
        idx = np.append(idx, fine.size - 1)
    coarse_t = fine[idx]
    raw = solver.run(inp.theta0_rad, inp.omega0_rad_per_s, inp.state0, inp.schedule_t_s,
                     inp.schedule_torque_nm, coarse_t, duration)
    coarse = result_from_raw(system, "exact", coarse_t, raw)
    windows = _windows(system, coarse, ctx, n_impact_windows)
    th, om, ts = [raw.theta_rad], [raw.omega_rad_per_s], [coarse_t]
    for a, b in windows:
        t_a = float(coarse_t[a])
        k = np.searchsorted(raw.state_t_s, t_a, side="right") - 1
        state = tuple(int(s) for s in raw.states[max(int(k), 0)])
        sched = np.searchsorted(inp.schedule_t_s, t_a, side="right") - 1
        st = np.maximum(inp.schedule_t_s[sched:] - t_a, 0.0)
        tq = inp.schedule_torque_nm[sched:]
        t_win = fine[idx[a]:idx[b] + 1]
        w = solver.run(raw.theta_rad[:, a], raw.omega_rad_per_s[:, a], state, st, tq,
                       t_win - t_a, float(coarse_t[b]) - t_a)
        th.append(w.theta_rad)
        om.append(w.omega_rad_per_s)
        ts.append(t_win)
    t_all = np.concatenate(ts)
    t_u, first = np.unique(t_all, return_index=True)  # coarse samples win over window copies
    merged = RawResult(np.concatenate(th, axis=1)[:, first], np.concatenate(om, axis=1)[:, first],
                       raw.state_t_s, raw.states, raw.events, raw.wall_s)
    return result_from_raw(system, "exact", t_u, merged)


def _windows(system: System, r: SimulationResult, ctx: MetricContext, n_impacts: int
             ) -> list[tuple[int, int]]:
    """Merged ranges [a, b] of coarse sample indices to refine on the fine grid."""
    last = r.t_s.size - 1
    centres = [int(np.argmax(np.abs(r.channels[c.name]))) for c in system.channels]
    acc = pinion_acceleration(r, ctx)
    if acc is not None and acc.size:
        centres.append(int(np.argmax(np.abs(acc))))
    spans = [(max(k - 1, 0), min(k + 1, last)) for k in centres]
    hardest = sorted(r.impacts, key=lambda i: -abs(i.rel_velocity_m_per_s))[:n_impacts]
    for imp in hardest:
        k = int(np.searchsorted(r.t_s, imp.t_s, side="right")) - 1
        spans.append((max(k, 0), min(k + 2, last)))
    merged: list[tuple[int, int]] = []
    for a, b in sorted(s for s in spans if s[1] > s[0]):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged
