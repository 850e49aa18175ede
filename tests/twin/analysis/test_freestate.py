"""The state fitted to a free response (twin.analysis.freestate, issue 12 section 5)."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from twin.analysis.freestate import contact_state, fit_free_state
from twin.analysis.metrics import nrmse
from twin.analysis.testrun import TWIST_CHANNELS
from twin.experiments.registry import build_experiment, static_equilibrium
from twin.powertrain.models import get_model
from twin.solvers.exact.solver import ExactSolver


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
