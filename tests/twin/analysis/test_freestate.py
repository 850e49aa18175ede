"""The state fitted to a free response (twin.analysis.freestate, issue 12 section 5)."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from twin.analysis.freestate import (
    ROCKED_CANDIDATES,
    ROCKED_HANDS,
    contact_state,
    fit_free_state,
    rocked_start,
)
from twin.analysis.metrics import nrmse
from twin.analysis.testrun import TWIST_CHANNELS
from twin.experiments.registry import build_experiment, static_equilibrium
from twin.powertrain.models import get_model
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import solve


def test_free_state_fit_recovers_a_response_the_model_can_make() -> None:
    """A free response the twin itself makes from a known state (the estimator's check, not
    fidelity): fitted from the rest, the state reproduces it beyond the fit window."""
    system = get_model("rig")
    solver = ExactSolver(system)
    n = system.n_dof
    q = build_experiment("rocking", system).torque_after_nm
    rest, st = static_equilibrium(system, q)
    rows = {ch: system.channel("twist_" + ch).evaluate(np.eye(n)) for ch in TWIST_CHANNELS}
    # the truth in the span the fit searches (the rest state's modes below 60 Hz, computed
    # here with scipy), a swing of ~1 cm of axle twist: through the pawl and final-drive
    # lashes hundreds of times in the second (contact events), so the fit is non-linear
    lam, phi = scipy.linalg.eigh(system.contact_stiffness(st), system.inertia_kgm2)
    low = np.sqrt(np.clip(lam, 0, None)) / (2 * np.pi) <= 60.0
    phi, w = phi[:, low], np.sqrt(np.clip(lam[low], 0, None))
    amp = 1.2e-2 / np.abs(rows["axle_left"] @ phi)
    rng = np.random.default_rng(5)
    theta0 = rest + phi @ (amp * rng.uniform(-1, 1, phi.shape[1]))
    omega0 = phi @ (w * amp * rng.uniform(-1, 1, phi.shape[1]))
    t = np.arange(0, 2001) / 2000.0
    truth = solver.run(theta0, omega0, contact_state(system, theta0), np.zeros(1), q[None, :],
                       t, 1.0)
    meas = {ch: rows[ch] @ truth.theta_rad for ch in TWIST_CHANNELS}
    valid = {ch: np.ones(t.size, dtype=bool) for ch in TWIST_CHANNELS}
    fs = fit_free_state(system, solver, q, rows, t, meas, valid, rest, np.zeros(n))
    got = solver.run(fs.theta_rad, fs.omega_rad_per_s, fs.state, np.zeros(1), q[None, :], t,
                     1.0)
    assert sum(1 for _ in truth.events) > 100
    # the exact model reproduces its own response: what is left is the solver's event
    # location (1e-12 s) and the least-squares tolerance (1e-8 in cost), amplified through
    # the contact events of the second after the window
    for ch in TWIST_CHANNELS:
        assert fs.nrmse[ch] < 1e-6, (ch, fs.nrmse)
        assert nrmse(t, meas[ch], rows[ch] @ got.theta_rad, 1.0) < 1e-4, ch
    assert st == contact_state(system, rest)


def test_rocked_start_finds_the_rocking_a_free_response_came_from() -> None:
    """A free response the twin makes from the hands-off of one of the searched rockings (the
    estimator's check): that rocking and instant come out, with nothing left over."""
    system = get_model("rig")
    solver = ExactSolver(system)
    n = system.n_dof
    t_m = system.load.mean_load_torque_nm if system.load is not None else 0.0
    hand = ROCKED_HANDS[6]
    setup = build_experiment("rocking", system, hand_torque_nm=hand * t_m)
    t_off = setup.parameters["rock_cycles"] / setup.parameters["rock_frequency_hz"]
    at = solve(system, setup, t_eval_s=np.array([t_off]), duration_s=t_off + 1e-3,
               exact_solver=solver)
    q = setup.torque_after_nm
    rows = {ch: system.channel("twist_" + ch).evaluate(np.eye(n)) for ch in TWIST_CHANNELS}
    t = np.arange(0, 801) / 2000.0
    free = solver.run(at.theta_rad[:, 0], at.omega_rad_per_s[:, 0],
                      contact_state(system, at.theta_rad[:, 0]), np.zeros(1), q[None, :], t,
                      float(t[-1]))
    meas = {ch: rows[ch] @ free.theta_rad for ch in TWIST_CHANNELS}
    theta, omega, picked = rocked_start(system, solver, q, rows, t, meas)
    assert picked["hand_x_mean_load"] == hand and picked["offset_s"] == 0.0
    assert picked["runs"] == len(ROCKED_HANDS) * ROCKED_CANDIDATES
    np.testing.assert_allclose(theta, at.theta_rad[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(omega, at.omega_rad_per_s[:, 0], rtol=0, atol=1e-9)
