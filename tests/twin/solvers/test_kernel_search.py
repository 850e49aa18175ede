"""The compiled event search's shortcuts keep what it finds.

The modal factors exp(lambda tau) are computed branch-free (LLVM fuses cos and sin into one
sincos call): checked bit for bit against CPython's math/cmath (the same libm, another code
path) for every regime's eigenvalues of the rig. The march over an uncertain interval ends
where the uncertain functions' safe radii back from its end begin: checked on 200
Latin-hypercube variants of experiment II (its first clunk; the chatter after it, from about
0.3 s on, amplifies round-off beyond that model) against the independent numpy loop,
the contact sequences equal and the times within the round-off the dynamics amplify
(tests/twin/_roundoff.py).
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from tests.twin._roundoff import RESTART_ROUNDOFF, amplification, impact_time_tol_s
from twin.experiments.registry import build_experiment_hinted
from twin.powertrain.models import get_model
from twin.solvers.exact.regime import VALID
from twin.solvers.exact.samples import peak_run
from twin.solvers.exact.solver import ExactSolver
from twin.sweep.apply import split
from twin.sweep.metrics import MetricContext
from twin.sweep.sampling import _plan
from twin.sweep.spec import build_cases, parse_range

RUN_S = 0.29  # the first clunk of every variant, before the chatter that follows it
N_CASES = 200


@pytest.fixture(scope="module")
def solver() -> ExactSolver:
    pytest.importorskip("numba", exc_type=ImportError)
    s = ExactSolver(get_model("rig"), backend="numba")
    assert s.backend == "numba"
    return s


def _taus(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate(([0.0, 5e-324, 1e-14, 0.01], rng.uniform(0.0, 3.0, 300)))


def test_modal_factors_are_the_branchy_formulas_bits(solver: ExactSolver) -> None:
    from twin.solvers.exact import kernel  # lazy: numba only

    tables = solver._tables
    assert tables is not None
    rng = np.random.default_rng(3)
    checked = 0
    for r in np.flatnonzero(tables.valid == VALID):
        nh = int(tables.nh_r[r])
        lr, li = tables.lam_r[r], tables.lam_i[r]
        er, ei, mag = np.empty(nh), np.empty(nh), np.empty(nh)
        for tau in _taus(rng):
            kernel._exp_at(nh, lr, li, float(tau), er, ei, mag)
            for j in range(nh):
                # the former formula: exp, cos, sin skipped for real and undamped modes
                a = math.exp(lr[j] * tau) if lr[j] != 0.0 else 1.0
                want = ((a * math.cos(li[j] * tau), a * math.sin(li[j] * tau))
                        if li[j] != 0.0 else (a, a * (li[j] * tau)))
                assert (er[j], ei[j], mag[j]) == (*want, a)
                checked += 1
    assert checked > 1000


def test_peak_search_exponentials_are_cmaths_bits(solver: ExactSolver) -> None:
    from twin.solvers.exact import peaks  # lazy: numba only

    tables = solver._tables
    assert tables is not None
    rng = np.random.default_rng(4)
    r = int(np.flatnonzero(tables.valid == VALID)[0])
    for j in range(int(tables.nh_r[r])):
        lam = complex(tables.lam_r[r, j], tables.lam_i[r, j])
        for tau in _taus(rng):
            assert peaks._cexp(lam, float(tau)) == cmath.exp(lam * float(tau))


def test_the_event_search_finds_the_numpy_loops_events_over_many_variants(
    solver: ExactSolver,
) -> None:
    system = solver.system
    ref = ExactSolver(system, backend="numpy")
    ranges = [parse_range("mass_kg=15:25", bounds=True),
              parse_range("mean_load_torque_nm=27.37:33.45", bounds=True)]
    lash = np.array([c.lash_m for c in system.clearances])
    hint: tuple[int, ...] | None = None
    total = 0
    for case in build_cases(ranges, "lhs", N_CASES, seed=1):
        st = build_experiment_hinted("mass-release-2", system, hint, duration_s=RUN_S,
                                     **split(case.as_dict())[2])
        hint = st.state0
        plan = _plan(system, RUN_S, 5e-4, 0.01, MetricContext(system, st.to_inputs()), True,
                     True)
        got = peak_run(solver, st.theta0_rad, st.omega0_rad_per_s, st.state0,
                       st.schedule_t_s, st.schedule_torque_nm, plan.t, plan.dt_out_s, RUN_S,
                       plan.out_c, plan.out_d)
        assert got is not None
        want = ref.run(st.theta0_rad, st.omega0_rad_per_s, st.state0, st.schedule_t_s,
                       st.schedule_torque_nm, plan.t, RUN_S).events
        assert [(e.clearance, e.new_side) for e in want] == list(
            zip(got.event_clearance.tolist(), got.event_new_side.tolist(), strict=True))
        # every event restarts both loops (2 restarts): their round-off, amplified by the
        # dynamics (measured on this variant's masses), moves the later roots
        amp = amplification(system, RUN_S, mass_kg=case.as_dict()["mass_kg"])
        tol = 2 * max(len(want), 1) * RESTART_ROUNDOFF * amp
        for e, t_s, v in zip(want, got.event_t_s, got.event_rel_velocity_m_per_s, strict=True):
            assert abs(t_s - e.t_s) <= impact_time_tol_s(tol, lash[e.clearance], v)
        total += len(want)
    assert total > 10 * N_CASES
