"""The twin's state at an instant, fitted to the measured free response after it.

A rocking test recorded the paper's way starts at the hands-off: nothing before it tells where
the driveline was. And where the hands-on phase is recorded, a hand torque fitted on it gives the
state at the hands-off only as well as the twin reproduces the rocking. So the state at the
hands-off is fitted directly: the coordinates and velocities, moved along the twin's lowest modes
(of the contact state the guess is in), that make the simulated free response overlay the measured
twist channels over a short window after it (scipy ``least_squares``, each residual one exact run
of the piecewise-linear model, so lash crossings inside the window are exact).

No I/O.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import eigh

from twin.errors import ExperimentError
from twin.experiments.registry import build_experiment
from twin.model.system import System
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import solve

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

FREE_WINDOW_S = 0.4  # a half period of the first (shuffle) mode: amplitude and phase both seen
FREE_MODES = 4  # the lowest modes: shuffle and axles (the rest state has 3 below 60 Hz)
FREE_MAX_HZ = 60.0  # above this the gauges see nothing that survives the window
CONTINUATION = (0.125, 0.25, 0.5, 1.0)  # fractions of the window the fit grows through
ROCKED_HANDS = tuple(np.geomspace(0.1, 8.0, 10))  # hand torques of the rocked starts / T_M
ROCKED_CANDIDATES = 24  # states per simulated rocking, over its last cycle
NO_LOAD_SCALE_NM = 30.0  # hand-torque scale of a model without a load (a powertrain model)


@dataclass(frozen=True)
class FreeStart:
    """A fitted state (model time of the window's start), how well it fits, and the modes used.

    ``theta_rad``, ``omega_rad_per_s`` (n_dof,); ``nrmse`` per channel over the window (RMS of
    the residual over the measured peak-to-peak there).
    """

    theta_rad: FloatArray
    omega_rad_per_s: FloatArray
    state: tuple[int, ...]
    nrmse: dict[str, float]
    window_s: float
    modes_hz: tuple[float, ...]
    solves: int


def contact_state(system: System, theta_rad: FloatArray) -> tuple[int, ...]:
    """The contact state of the clearances at a configuration (the registry's convention:
    closed on a flank beyond half the lash, else open)."""
    out = []
    for c in system.clearances:
        x = float(c.displacement_m(theta_rad))
        out.append(0 if abs(x) <= 0.5 * c.lash_m else int(np.sign(x)))
    return tuple(out)


def free_modes(system: System, state: tuple[int, ...], n_modes: int = FREE_MODES
               ) -> tuple[FloatArray, FloatArray]:
    """Mass-normalised mode shapes (n_dof, k) and frequencies (k,) Hz, lowest first."""
    k = system.contact_stiffness(state)
    lam, phi = eigh(k, system.inertia_kgm2)
    hz = np.sqrt(np.clip(lam, 0.0, None)) / (2 * np.pi)
    keep = np.flatnonzero(hz <= FREE_MAX_HZ)[:n_modes]
    return phi[:, keep], hz[keep]


def closest_free_response(system: System, solver: ExactSolver, torque_nm: FloatArray,
                          rows: Mapping[str, FloatArray], t_s: FloatArray,
                          measured_rad: Mapping[str, FloatArray], theta_rad: FloatArray,
                          omega_rad_per_s: FloatArray, *, window_s: float = FREE_WINDOW_S,
                          centred: bool = False) -> tuple[int, float]:
    """Which candidate state starts the free response closest to the measured one.

    ``theta_rad``, ``omega_rad_per_s`` (n_dof, m): the candidates; one exact run each over
    ``window_s`` under ``torque_nm``, the measured samples thinned tenfold, each channel
    weighed by its measured range there. ``centred``: each channel's mean residual is removed
    first (offsets that are not the state's business). Returns the index and its cost.
    """
    chans = [ch for ch in rows if ch in measured_rad]
    win = np.flatnonzero((t_s >= 0.0) & (t_s <= window_s))[::10]
    tw = t_s[win]
    meas = np.array([measured_rad[ch][win] for ch in chans])
    scale = np.maximum(np.nanmax(meas, axis=1) - np.nanmin(meas, axis=1), 1e-12)
    row_mat = np.array([rows[ch] for ch in chans])
    q = np.asarray(torque_nm, dtype=float)
    costs = np.empty(theta_rad.shape[1])
    for j in range(costs.size):
        th, om = theta_rad[:, j], omega_rad_per_s[:, j]
        raw = solver.run(th, om, contact_state(system, th), np.zeros(1), q[None, :], tw,
                         float(tw[-1]))
        d = (row_mat @ raw.theta_rad - meas) / scale[:, None]
        if centred:
            d -= np.nanmean(d, axis=1, keepdims=True)
        costs[j] = float(np.nansum(d ** 2))
    best = int(np.argmin(costs))
    return best, float(costs[best])


def rocking_scale_nm(system: System) -> float:
    """The torque a rocking's hand torques are scaled by: the mean load per side, or
    :data:`NO_LOAD_SCALE_NM` for a model without a load (a powertrain model)."""
    return system.load.mean_load_torque_nm if system.load is not None else NO_LOAD_SCALE_NM


def rocked_start(system: System, solver: ExactSolver, torque_nm: FloatArray,
                 rows: Mapping[str, FloatArray], t_s: FloatArray,
                 measured_rad: Mapping[str, FloatArray], *, window_s: float = FREE_WINDOW_S
                 ) -> tuple[FloatArray, FloatArray, dict[str, float]]:
    """A start for :func:`fit_free_state` when nothing before the instant was recorded: the
    state of a simulated rocking (the registry's, hands of :data:`ROCKED_HANDS` times the mean
    load) within its last cycle whose free response over ``window_s`` is closest to the
    measured one (:func:`closest_free_response`).

    From the rest the fit stays in the loaded contact state and never finds the far flanks a
    rocked driveline is swinging between; a rocked state is already there. On the shipped
    rocking test cut at the hands-off: 0.13-0.14 over 1 s after the fit, against 0.29 from the
    rest (0.06-0.08 with the rig's identified values).

    Returns theta, omega (n_dof,) and what was picked (``hand_x_mean_load``, ``offset_s``
    before the simulated hands-off, ``runs``).
    """
    n = system.n_dof
    mean_load = rocking_scale_nm(system)
    best: tuple[float, FloatArray, FloatArray, dict[str, float]] = (
        np.inf, np.zeros(n), np.zeros(n), {})
    for hand in ROCKED_HANDS:
        setup = build_experiment("rocking", system, hand_torque_nm=float(hand * mean_load))
        f = setup.parameters["rock_frequency_hz"]
        off = setup.parameters["rock_cycles"] / f
        taus = off + np.linspace(-1.0 / f, 0.0, ROCKED_CANDIDATES)
        cand = solve(system, setup, t_eval_s=taus, duration_s=float(taus[-1]) + 1e-3,
                     exact_solver=solver)
        j, cost = closest_free_response(system, solver, torque_nm, rows, t_s, measured_rad,
                                        cand.theta_rad, cand.omega_rad_per_s,
                                        window_s=window_s)
        if cost < best[0]:
            best = (cost, cand.theta_rad[:, j], cand.omega_rad_per_s[:, j],
                    {"hand_x_mean_load": float(hand), "offset_s": float(taus[j] - off)})
    return best[1], best[2], {**best[3], "runs": float(len(ROCKED_HANDS) * ROCKED_CANDIDATES)}


def fit_free_state(system: System, solver: ExactSolver, torque_nm: FloatArray,
                   rows: Mapping[str, FloatArray], t_s: FloatArray,
                   measured_rad: Mapping[str, FloatArray], valid: Mapping[str, BoolArray],
                   theta_guess: FloatArray, omega_guess: FloatArray, *,
                   window_s: float = FREE_WINDOW_S, n_modes: int = FREE_MODES,
                   source: str = "test") -> FreeStart:
    """Fit the state at ``t_s = 0`` to the measured channels over ``[0, window_s]``.

    Parameters
    ----------
    torque_nm : (n_dof,) the constant torque after the instant (the mean load)
    rows : channel -> (n_dof,) row giving the channel's twist from theta
    t_s : (n,) sample times from the instant; measured_rad / valid : channel -> (n,) twist and
        the samples to use (not clipped, finite)
    theta_guess, omega_guess : (n_dof,) the start of the search (e.g. the rest, or the state a
        fitted hand torque gives)
    source : names the test in errors
    """
    win = (t_s >= 0.0) & (t_s <= window_s)
    chans = [ch for ch in rows if ch in measured_rad]
    use = {ch: win & valid[ch] & np.isfinite(measured_rad[ch]) for ch in chans}
    if sum(int(u.sum()) for u in use.values()) < 50:
        raise ExperimentError(f"{source}: fewer than 50 usable twist samples in the "
                              f"{window_s:g} s after the hands-off; cannot fit the free response")
    t_win = t_s[win]
    pos = {ch: np.flatnonzero(use[ch][win]) for ch in chans}
    scale = {ch: max(float(np.ptp(measured_rad[ch][use[ch]])), 1e-9) for ch in chans}
    row_mat = np.array([rows[ch] for ch in chans])
    sched_t = np.zeros(1)
    sched_q = np.asarray(torque_nm, dtype=float)[None, :]
    duration = float(t_win[-1])
    phi, hz = free_modes(system, contact_state(system, theta_guess), n_modes)
    k = phi.shape[1]
    w = 2 * np.pi * np.maximum(hz, 0.5)
    solves = 0

    def start(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        # velocities scaled by the mode's frequency so both halves are amplitudes in q units
        return theta_guess + phi @ x[:k], omega_guess + phi @ (w * x[k:])

    def residual(x: FloatArray, t_max: float = duration) -> FloatArray:
        nonlocal solves
        th0, om0 = start(x)
        n_t = int(np.searchsorted(t_win, t_max, side="right"))
        raw = solver.run(th0, om0, contact_state(system, th0), sched_t, sched_q, t_win[:n_t],
                         float(t_win[n_t - 1]))
        solves += 1
        y = row_mat @ raw.theta_rad
        return np.concatenate([(y[i, pos[ch][pos[ch] < n_t]]
                                - measured_rad[ch][use[ch]][pos[ch] < n_t]) / scale[ch]
                               for i, ch in enumerate(chans)])

    # amplitude scale of a mode: the measured twist range over the channels' modal rows
    gain = np.abs(row_mat @ phi).max(axis=0)
    x_scale = max(scale.values()) / np.maximum(np.r_[gain, gain], 1e-12)
    # the start: the guess, and the linear least-squares answer of the guess's contact state
    # (the response to a small step in each modal coordinate is linear while no lash is
    # crossed); the nonlinear fit runs from both and keeps the better
    r0 = residual(np.zeros(2 * k))
    eps = 1e-6 * x_scale
    basis = np.column_stack([(residual(eps[j] * np.eye(2 * k)[j]) - r0) / eps[j]
                             for j in range(2 * k)])
    x_lin, *_ = np.linalg.lstsq(basis, -r0, rcond=None)
    # solved in units of x_scale: scipy's finite-difference step is relative to max(1, |u|),
    # so u must be O(1) for the step to be a small fraction of a mode's amplitude. Lash
    # crossings make the cost non-convex: from the linear answer the window is grown in steps
    # (each fit starting from the last), which follows the minimum the short, nearly linear
    # start picks out; the plain fit from the guess over the whole window is the other start
    # lazy: scipy.optimize costs ~0.4 s to import, and only a rocking test fits a free state
    from scipy.optimize import least_squares

    def fit(u0: FloatArray, t_max: float) -> Any:
        return least_squares(lambda u: residual(u * x_scale, t_max), u0, method="trf",
                             diff_step=1e-4, max_nfev=60)

    grown = None
    u = x_lin / x_scale
    for frac in CONTINUATION:
        grown = fit(u, frac * duration)
        u = grown.x
    plain = fit(np.zeros(2 * k), duration)
    res = min((plain, grown), key=lambda r: float(r.cost))
    x_best = res.x * x_scale
    th0, om0 = start(x_best)
    r = residual(x_best)
    nrmse, i0 = {}, 0
    for ch in chans:
        n = pos[ch].size
        nrmse[ch] = float(np.sqrt(np.mean(r[i0:i0 + n] ** 2))) if n else float("nan")
        i0 += n
    return FreeStart(th0, om0, contact_state(system, th0), nrmse, window_s,
                     tuple(float(h) for h in hz), solves)
