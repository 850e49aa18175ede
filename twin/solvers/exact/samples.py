"""Samples of a short exact run without its events: one compiled-kernel call, no wrapping.

:class:`~twin.solvers.exact.solver.ExactSolver.run` wraps every event of a run into Python
records and allocates its buffers per call (~0.1 ms), which dominates a run of a few
milliseconds such as a sweep's refinement window (:mod:`twin.sweep.sampling`). This calls the
same kernel (:func:`twin.solvers.exact.kernel.run_kernel`, same arguments as
``ExactSolver._run_compiled``) and returns the sampled state only; it follows that call when
the kernel's signature changes (tests/twin/sweep/test_sampling.py compares the two runs).
Nothing here does I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin.solvers.exact.solver import ExactSolver

FloatArray = NDArray[np.float64]
State = tuple[int, ...]
_EVENT_CAPACITY = 4096


def sample_run(solver: ExactSolver, theta0: FloatArray, omega0: FloatArray, state0: State,
               schedule_t_s: FloatArray, schedule_torque_nm: FloatArray, t_out: FloatArray,
               dt_out_s: float, duration_s: float) -> tuple[FloatArray, FloatArray] | None:
    """(theta (n_dof, n), omega (n_dof, n)) at ``t_out`` (sorted, from 0 on, uniform with step
    ``dt_out_s`` or ``dt_out_s`` = 0), or None when the compiled kernel cannot run it alone
    (no kernel, a state it does not tabulate, more events than its buffer, chatter): the caller
    then uses ``solver.run``."""
    kern, tables = solver._kernel, solver._tables
    reg0 = solver._index.get(tuple(int(s) for s in state0))
    if kern is None or tables is None or reg0 is None:
        return None
    n = solver.system.n_dof
    theta_out = np.empty((n, t_out.size))
    omega_out = np.empty((n, t_out.size))
    x_end = np.empty(2 * n)
    info = np.zeros(5)
    breaks = np.append(schedule_t_s[1:], math.inf)
    status = kern.run_kernel(
        tables, np.asarray(theta0, dtype=float), np.asarray(omega0, dtype=float), reg0,
        breaks, np.ascontiguousarray(schedule_torque_nm, dtype=float),
        np.ascontiguousarray(t_out), float(dt_out_s), float(duration_s), _EVENT_CAPACITY,
        theta_out, omega_out, np.empty(_EVENT_CAPACITY),
        np.empty(_EVENT_CAPACITY, dtype=np.int64), np.empty(_EVENT_CAPACITY, dtype=np.int64),
        np.empty(_EVENT_CAPACITY), x_end, info)
    if status != kern.OK:
        return None
    k_out = int(info[1])
    if k_out < t_out.size:  # samples at exactly the end time: the end state
        theta_out[:, k_out:] = x_end[:n, None]
        omega_out[:, k_out:] = x_end[n:, None]
    return theta_out, omega_out


@dataclass(frozen=True)
class PeakRun:
    """What :func:`peak_run` returns: a run's events as arrays (m,) and its output peaks (k,)."""

    event_t_s: FloatArray
    event_clearance: NDArray[np.int64]
    event_new_side: NDArray[np.int64]  # side in contact after the event (0: separation)
    event_rel_velocity_m_per_s: FloatArray
    peaks: FloatArray  # max |out_c @ x + out_d @ dx/dt| over the run, x = [theta; omega]


def peak_run(solver: ExactSolver, theta0: FloatArray, omega0: FloatArray, state0: State,
             schedule_t_s: FloatArray, schedule_torque_nm: FloatArray, t_out: FloatArray,
             dt_out_s: float, duration_s: float, out_c: FloatArray, out_d: FloatArray
             ) -> PeakRun | None:
    """The run's events and the exact peaks of linear outputs (rows of ``out_c``, ``out_d``,
    shape (k, 2 n_dof)) from one compiled call (:func:`twin.solvers.exact.kernel.run_peaks`);
    ``t_out`` only guides its event search (the samples are not kept). None when the kernel
    cannot run it alone (as :func:`sample_run`)."""
    kern, tables = solver._kernel, solver._tables
    reg0 = solver._index.get(tuple(int(s) for s in state0))
    if kern is None or tables is None or reg0 is None or solver.system.frictions:
        return None
    n = solver.system.n_dof
    cap = _EVENT_CAPACITY
    ev_t, ev_vel = np.empty(cap), np.empty(cap)
    ev_fn, ev_reg = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
    info = np.zeros(5)
    peaks = np.zeros(out_c.shape[0])
    status = kern.run_peaks(
        tables, np.asarray(theta0, dtype=float), np.asarray(omega0, dtype=float), reg0,
        np.append(schedule_t_s[1:], math.inf),
        np.ascontiguousarray(schedule_torque_nm, dtype=float), np.ascontiguousarray(t_out),
        float(dt_out_s), float(duration_s), cap, ev_t, ev_fn, ev_reg, ev_vel, np.empty(2 * n),
        info, np.ascontiguousarray(out_c, dtype=float), np.ascontiguousarray(out_d, dtype=float),
        peaks)
    if status != kern.OK:
        return None
    m = int(info[0])
    fn, reg = ev_fn[:m], ev_reg[:m]
    clear = tables.ev_clear[reg, fn]
    new_side = solver._sides[tables.trans[reg, fn], clear]
    return PeakRun(ev_t[:m].copy(), clear, new_side, ev_vel[:m].copy(), peaks)

