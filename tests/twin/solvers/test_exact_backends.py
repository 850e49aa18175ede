"""The exact solver's compiled loop (numba) against its pure-numpy loop, and backend selection.

Both implement the same certified event search on the same closed-form solution, so on the rig's
experiment II (about a hundred contact changes, grazing chatter at the final drive and the pawl)
they must find the same events in the same order at the same times. The numpy path is checked
against closed forms and Radau in test_solvers.py; here it is the independent reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import SolverError
from twin.experiments.registry import build_experiment
from twin.powertrain.models import get_model
from twin.solvers.exact.solver import ExactSolver, RawResult
from twin.solvers.integrate import output_grid


def _run(solver: ExactSolver, t_out: np.ndarray, duration_s: float) -> RawResult:
    system = solver.system
    inp = build_experiment("mass-release-2", system, duration_s=duration_s).to_inputs()
    assert inp.state0 is not None
    return solver.run(inp.theta0_rad, inp.omega0_rad_per_s, inp.state0, inp.schedule_t_s,
                      inp.schedule_torque_nm, t_out, duration_s)


def _assert_same(a: RawResult, b: RawResult) -> None:
    assert len(a.events) == len(b.events) > 20
    for ea, eb in zip(a.events, b.events, strict=True):
        assert (ea.clearance, ea.new_side, ea.old_side) == (eb.clearance, eb.new_side, eb.old_side)
        assert abs(ea.t_s - eb.t_s) < 1e-9
        assert ea.rel_velocity_m_per_s == pytest.approx(eb.rel_velocity_m_per_s, rel=1e-6,
                                                        abs=1e-9)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_allclose(a.state_t_s, b.state_t_s, rtol=0.0, atol=1e-9)
    # Event times agree to ~1e-10 s (grazing crossings are ill-conditioned); a sample just after
    # an impact then differs by that times the contact acceleration.
    for xa, xb, tol in ((a.theta_rad, b.theta_rad, 1e-8),
                        (a.omega_rad_per_s, b.omega_rad_per_s, 1e-6)):
        assert xa.shape == xb.shape
        assert np.abs(xa - xb).max() <= tol * np.abs(xb).max()


@pytest.fixture(scope="module")
def solvers() -> tuple[ExactSolver, ExactSolver]:
    pytest.importorskip("numba", exc_type=ImportError)
    system = get_model("rig")
    fast = ExactSolver(system, backend="numba")
    slow = ExactSolver(system, backend="numpy")
    assert (fast.backend, slow.backend) == ("numba", "numpy")
    return fast, slow


def test_compiled_loop_matches_numpy_loop_on_uniform_grid(
    solvers: tuple[ExactSolver, ExactSolver],
) -> None:
    fast, slow = solvers
    t = output_grid(1.0, 5e-4)
    _assert_same(_run(fast, t, 1.0), _run(slow, t, 1.0))


def test_compiled_loop_matches_numpy_loop_on_uneven_grid(
    solvers: tuple[ExactSolver, ExactSolver],
) -> None:
    fast, slow = solvers
    rng = np.random.default_rng(7)
    t = np.concatenate(([0.0], np.sort(rng.uniform(0.0, 0.8, 700)), [0.8]))
    _assert_same(_run(fast, t, 0.8), _run(slow, t, 0.8))


def test_compiled_loop_grows_its_event_buffer(solvers: tuple[ExactSolver, ExactSolver]) -> None:
    system = solvers[0].system
    small = ExactSolver(system, backend="numba")
    small._event_capacity = 3  # forces reruns with a larger buffer
    t = output_grid(0.7, 5e-4)
    _assert_same(_run(small, t, 0.7), _run(solvers[1], t, 0.7))


def test_unknown_backend_is_rejected() -> None:
    with pytest.raises(SolverError, match="backend"):
        ExactSolver(get_model("rig"), backend="fortran")


def test_numpy_backend_is_selectable() -> None:
    assert ExactSolver(get_model("rig"), backend="numpy").backend == "numpy"
