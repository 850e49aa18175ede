"""A rocking test's twin for the identification: the state at the hands-off fitted to the free
response (:func:`twin.analysis.freestate.fit_free_state`) from a start that rocks as the test.

The free-state fit searches along the twin's lowest modes of one contact state, from its guess.
From the rest (replay's guess for a test recorded from the hands-off on) it stays in the loaded
contact state and never reaches the far flank the rocking bangs on, so the lashes cannot show.
Where the hands-on phase is recorded, the hand-fitted twin (replay's ``rocking_start="hands"``)
gives states that do rock across the lashes: its states within half a first-mode period of its
hands-off are candidates (:data:`CANDIDATE_SPAN_S`), each scored by one free response over the
fit window, and the best one starts the free-state fit. Without a hands-on phase the rest is
the guess, as in replay. No I/O beyond the recording already loaded.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from twin.analysis.calibration import SensorMap
from twin.analysis.freestate import FREE_WINDOW_S, contact_state, fit_free_state
from twin.analysis.measured import STRAIN_MESSAGE, MeasuredTest
from twin.analysis.replay import TwinSetup, clipped_masks, twin_setup
from twin.analysis.rigfile import GaugeCalibration
from twin.analysis.testrun import TWIST_CHANNELS
from twin.errors import ExperimentError
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import solve

CANDIDATE_SPAN_S = 0.35  # about half the first mode's period (1.4 Hz) either side
N_CANDIDATES = 15


def _measured_rad(measured: MeasuredTest, smap: SensorMap
                  ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    block = measured.block(STRAIN_MESSAGE)
    clip = clipped_masks(measured, smap)
    rad = {}
    for ch in TWIST_CHANNELS:
        v = smap.to_rad(ch, block.signal(smap.calibration(ch).signal))
        rad[ch] = np.where(clip[ch], np.nan, v)
    return measured.t_s(STRAIN_MESSAGE), rad


def rocking_twin(measured: MeasuredTest, params_path: Path,
                 gauges: dict[str, GaugeCalibration] | None,
                 window_s: float = FREE_WINDOW_S) -> TwinSetup:
    """The twin of a rocking test from its hands-off on (model time 0 there), the state fitted
    to the free response over ``window_s`` (see the module doc). ``info["start"]`` says how."""
    try:
        hands = twin_setup(measured, params_path=params_path, gauges=gauges,
                           rocking_start="hands")
    except ExperimentError:  # recorded the paper's way: no hands-on phase, the rest is the guess
        return twin_setup(measured, params_path=params_path, gauges=gauges,
                          rocking_start="free")
    system, smap = hands.system, hands.sensor_map
    t_s, rad = _measured_rad(measured, smap)
    q = hands.setup.torque_after_nm
    n = system.n_dof
    rows = {ch: system.channel("twist_" + ch).evaluate(np.eye(n)) for ch in TWIST_CHANNELS}
    taus = hands.shift_s + np.linspace(-CANDIDATE_SPAN_S, CANDIDATE_SPAN_S, N_CANDIDATES)
    cand = solve(system, hands.setup, t_eval_s=taus, duration_s=float(taus[-1]))
    solver = ExactSolver(system)
    win = np.flatnonzero((t_s >= 0.0) & (t_s <= window_s))[::10]
    tw = t_s[win]
    row_mat = np.array([rows[ch] for ch in TWIST_CHANNELS])
    meas = np.array([rad[ch][win] for ch in TWIST_CHANNELS])
    scale = np.nanmax(meas, axis=1) - np.nanmin(meas, axis=1)
    best, best_cost = 0, np.inf
    for j in range(taus.size):
        th, om = cand.theta_rad[:, j], cand.omega_rad_per_s[:, j]
        raw = solver.run(th, om, contact_state(system, th), np.zeros(1), q[None, :], tw,
                         float(tw[-1]))
        d = (row_mat @ raw.theta_rad - meas) / scale[:, None]
        d -= np.nanmean(d, axis=1, keepdims=True)  # offsets are not the state's business
        cost = float(np.nansum(d ** 2))
        if cost < best_cost:
            best, best_cost = j, cost
    valid = {ch: np.isfinite(v) for ch, v in rad.items()}
    fs = fit_free_state(system, solver, q, rows, t_s, rad, valid,
                        cand.theta_rad[:, best], cand.omega_rad_per_s[:, best],
                        window_s=window_s, source=measured.source)
    setup = replace(hands.setup, torque_before_nm=q, theta0_rad=fs.theta_rad,
                    omega0_rad_per_s=fs.omega_rad_per_s, state0=fs.state,
                    schedule_t_s=np.zeros(1), schedule_torque_nm=q[None, :].copy(),
                    duration_s=max(hands.setup.duration_s - hands.shift_s, 1e-3))
    info = {"start": "free response from the hand-fitted rocking",
            "candidate_offset_s": float(taus[best] - hands.shift_s),
            "free_window_nrmse": fs.nrmse, "free_solves": fs.solves + taus.size}
    return TwinSetup(system, setup, smap, 0.0, info)
