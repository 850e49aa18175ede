"""Round-off bounds for runs of the exact solver that restart at other instants.

A restart maps the state into the regime's modal coordinates and back, which loses about
``RESTART_ROUNDOFF`` of it; which bits are lost differs between CPUs and BLAS kernels. The motion
after the restart amplifies that error (the impacts most of all). Two runs of the same test that
restart ``n`` times in all therefore agree to ``n * RESTART_ROUNDOFF * amplification``, where the
amplification is measured by perturbing the initial state far above round-off, so it is the
dynamics' own figure, the same on every machine.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twin.analysis.testrun import TWIST_CHANNELS
from twin.experiments.registry import build_experiment
from twin.model.system import System
from twin.solvers.integrate import solve

#: eps (2.2e-16) times the eigenvector condition of the rig model (a few thousand, from its
#: spread of inertias), rounded up
RESTART_ROUNDOFF = 1e-12


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def amplification(system: System, duration_s: float, mass_kg: float = 20.0,
                  arm_length_m: float = 0.6) -> float:
    """Largest relative twist error at the end of ``duration_s`` of a mass release per unit
    relative error of the initial state: about 11 before the first impact of experiment II, a few
    hundred after its impacts."""
    setup = build_experiment("mass-release-2", system, mass_left_kg=mass_kg,
                             mass_right_kg=mass_kg, arm_length_m=arm_length_m,
                             duration_s=duration_s)
    t_s = np.linspace(0.0, duration_s, 2001)
    ref = solve(system, setup, t_eval_s=t_s)
    theta = setup.theta0_rad * (1.0 + 1e-10 * np.random.default_rng(0).standard_normal(
        system.n_dof))
    got = solve(system, dataclasses.replace(setup, theta0_rad=theta), t_eval_s=t_s)
    return max(rel_err(got.channels["twist_" + ch], ref.channels["twist_" + ch])
               for ch in TWIST_CHANNELS) / 1e-10


def restart_tol(system: System, duration_s: float, restarts: int, mass_kg: float = 20.0,
                arm_length_m: float = 0.6) -> float:
    """Bound on the relative twist or gap difference of two runs restarting ``restarts`` times
    in all (worst case: every restart's round-off amplified fully, added linearly)."""
    return max(restarts, 1) * RESTART_ROUNDOFF * amplification(
        system, duration_s, mass_kg, arm_length_m)


def impact_time_tol_s(tol: float, gap_scale_m: float, closing_m_per_s: float) -> float:
    """An impact is a zero of the gap: a gap error ``tol * gap_scale_m`` moves it by that over
    the closing speed; 1 ns more for integer-nanosecond stamps."""
    return 1e-9 + tol * gap_scale_m / abs(closing_m_per_s)
