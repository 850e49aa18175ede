"""The exact solver's compiled loop (numba) against its pure-numpy loop, and backend selection.

Both implement the same certified event search on the same closed-form solution, so on the rig's
experiment II (about a hundred contact changes, grazing chatter at the final drive and the pawl)
they must find the same events in the same order at the same times. The numpy path is checked
against closed forms and Radau in test_solvers.py; here it is the independent reference.

With dry friction on the tyres both loops take the same stick/slip decisions (the holding torque
against the stiction limit) at the same instants; their trajectories differ by the round-off of
each restart, amplified by the dynamics (tests/twin/_roundoff.py).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from tests.twin._roundoff import rel_err, restart_tol
from twin.errors import SolverError
from twin.experiments.registry import build_experiment
from twin.model.paramfile import DEFAULT_RIG_PARAMS, params_from_mapping, read_toml
from twin.model.rig import build_rig
from twin.model.system import Friction, System
from twin.powertrain.models import get_model
from twin.solvers.exact.regime import VALID
from twin.solvers.exact.solver import ExactSolver, RawResult
from twin.solvers.integrate import output_grid


def _run(solver: ExactSolver, t_out: np.ndarray, duration_s: float,
         experiment: str = "mass-release-2") -> RawResult:
    system = solver.system
    inp = build_experiment(experiment, system, duration_s=duration_s).to_inputs()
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


# --- dry friction -----------------------------------------------------------------------------

# experiment: duration, s (experiment II up to its first grazing chatter, where a 1e-10
# perturbation of the start already changes the number of impacts)
FRICTION_RUNS = {"mass-release-1": 0.7, "mass-release-2": 0.4}


def _friction_rig() -> System:
    """The rig with Coulomb friction at both tyres, stiction above sliding on the left one."""
    data = read_toml(DEFAULT_RIG_PARAMS)
    data["friction"] = [
        {"coordinate": "tyre_left", "torque_nm": 4.0, "stiction_torque_nm": 5.0},
        {"coordinate": "tyre_right", "torque_nm": 4.0},
    ]
    return build_rig(params_from_mapping(data, "test"))


@pytest.fixture(scope="module")
def friction_runs() -> dict[str, tuple[ExactSolver, RawResult, RawResult]]:
    """Per experiment: the compiled solver, its run and the numpy loop's run."""
    pytest.importorskip("numba", exc_type=ImportError)
    system = _friction_rig()
    out = {}
    for name, dur in FRICTION_RUNS.items():
        fast = ExactSolver(system, backend="numba")
        slow = ExactSolver(system, backend="numpy")
        assert (fast.backend, slow.backend) == ("numba", "numpy")
        t = output_grid(dur, 5e-4)
        out[name] = (fast, _run(fast, t, dur, name), _run(slow, t, dur, name))
    return out


def _assert_same_with_friction(system: System, a: RawResult, b: RawResult,
                               experiment: str) -> None:
    # Same decisions in the same order; both locate each root to 1e-14 s on the same closed
    # form, so the instants differ by the round-off of the state (far below 1 ns).
    np.testing.assert_array_equal(a.friction_states, b.friction_states)
    np.testing.assert_allclose(a.friction_t_s, b.friction_t_s, rtol=0.0, atol=1e-9)
    assert len(a.events) == len(b.events)
    for ea, eb in zip(a.events, b.events, strict=True):
        assert (ea.clearance, ea.new_side, ea.old_side) == (eb.clearance, eb.new_side, eb.old_side)
        assert abs(ea.t_s - eb.t_s) < 1e-9
    np.testing.assert_array_equal(a.states, b.states)
    # Every contact event and stick/slip switch restarts the closed form; the amplification is
    # measured on this experiment's own masses.
    duration_s = FRICTION_RUNS[experiment]
    p = build_experiment(experiment, system, duration_s=duration_s).parameters
    assert p["mass_left_kg"] == p["mass_right_kg"]
    tol = restart_tol(system, duration_s, len(a.events) + len(a.friction_t_s),
                      mass_kg=p["mass_left_kg"], arm_length_m=p["arm_length_m"])
    assert rel_err(a.theta_rad, b.theta_rad) <= tol


def test_compiled_loop_matches_numpy_loop_with_tyre_friction_in_experiment_one(
    friction_runs: dict[str, tuple[ExactSolver, RawResult, RawResult]],
) -> None:
    fast, a, b = friction_runs["mass-release-1"]
    # held, slipping forward at the release, held, slipping back...: both tyres, both ways
    assert a.friction_states[0].tolist() == [0, 0]
    assert {0, 1, -1} == set(b.friction_states[:, 0].tolist()) == set(
        b.friction_states[:, 1].tolist())
    assert len(b.friction_t_s) > 8
    _assert_same_with_friction(fast.system, a, b, "mass-release-1")


def test_compiled_loop_matches_numpy_loop_with_friction_and_impacts(
    friction_runs: dict[str, tuple[ExactSolver, RawResult, RawResult]],
) -> None:
    fast, a, b = friction_runs["mass-release-2"]
    assert len(b.events) > 10 and len(b.friction_t_s) > 2  # clunk and stick/slip interleaved
    _assert_same_with_friction(fast.system, a, b, "mass-release-2")


def test_compiled_loop_builds_only_the_regimes_it_enters(
    friction_runs: dict[str, tuple[ExactSolver, RawResult, RawResult]],
) -> None:
    fast, a, _ = friction_runs["mass-release-1"]
    built = {st for st, r in fast._index.items() if fast._tables is not None
             and fast._tables.valid[r] == VALID}
    assert built == set(fast._cache)
    assert len(built) < len(fast._states) == 3**2 * 3**2  # two clearances, two frictions
    # no contact changes in experiment I: the regimes of its stick/slip timeline are built
    assert len(a.events) == 0
    assert {(*a.states[0].tolist(), *fr) for fr in a.friction_states.tolist()} <= built


def test_compiled_loop_grows_its_friction_buffer(
    friction_runs: dict[str, tuple[ExactSolver, RawResult, RawResult]],
) -> None:
    fast, _, b = friction_runs["mass-release-1"]
    small = ExactSolver(fast.system, backend="numba")
    small._event_capacity = 3  # fewer than the stick/slip switches: reruns with a larger one
    dur = FRICTION_RUNS["mass-release-1"]
    a = _run(small, output_grid(dur, 5e-4), dur, "mass-release-1")
    assert len(b.friction_t_s) > 3
    _assert_same_with_friction(fast.system, a, b, "mass-release-1")


def test_auto_backend_compiles_friction_models_unless_they_have_too_many_regimes() -> None:
    pytest.importorskip("numba", exc_type=ImportError)
    assert ExactSolver(_friction_rig()).backend == "numba"
    n = 9  # 3**9 stick/slip states: too many to tabulate
    many = System("chain", tuple(f"x{i}" for i in range(n)), np.eye(n), np.zeros((n, n)),
                  np.eye(n), frictions=tuple(Friction(f"f{i}", (i, None), 1.0, 1.0)
                                             for i in range(n)))
    assert ExactSolver(many).backend == "numpy"
    with pytest.raises(SolverError, match=r"chain.*regimes.*numpy"):
        ExactSolver(many, backend="numba")


def _assert_nonzeros_rebuild_the_maps(solver: ExactSolver) -> None:
    """The kernel sums the polynomial maps over their listed nonzero columns only: the lists
    must hold every nonzero entry, in increasing order, and nothing else."""
    tables = solver._tables
    assert tables is not None
    for dense, nz, nnz in ((tables.q2_map, tables.q2_nz, tables.q2_nnz),
                           (tables.eq_map, tables.eq_nz, tables.eq_nnz),
                           (tables.eqp_map, tables.eqp_nz, tables.eqp_nnz)):
        rows = dense.reshape(-1, dense.shape[-1])
        cols, counts = nz.reshape(rows.shape), nnz.reshape(-1)
        for row, c, k in zip(rows, cols, counts, strict=True):
            np.testing.assert_array_equal(c[:k], np.flatnonzero(row))
    # far fewer terms than the dense sums (which is the point of the lists)
    assert tables.q2_nnz.sum() < 0.5 * tables.q2_map[..., 0].size * tables.q2_map.shape[-1]


def test_the_polynomial_maps_nonzero_columns_are_complete(
    solvers: tuple[ExactSolver, ExactSolver],
    friction_runs: dict[str, tuple[ExactSolver, RawResult, RawResult]],
) -> None:
    _assert_nonzeros_rebuild_the_maps(solvers[0])  # tabulated up front
    _assert_nonzeros_rebuild_the_maps(friction_runs["mass-release-2"][0])  # filled as entered


def test_a_changed_peak_search_module_flushes_the_kernels_disk_cache() -> None:
    """numba keys its cache on the caller's file only: the kernel keeps the digest of peaks.py
    beside the cache and flushes it when they differ."""
    pytest.importorskip("numba", exc_type=ImportError)
    from twin.solvers.exact import kernel, peaks  # lazy: numba may be missing

    cache = getattr(kernel.run_loop, "_cache", None)
    if cache is None or not hasattr(cache, "cache_path"):
        pytest.skip("numba's cache internals moved; the guard is a no-op")
    kernel.refresh_peaks_cache()
    marker = Path(cache.cache_path) / kernel.PEAKS_DIGEST
    want = hashlib.blake2b(Path(peaks.__file__).read_bytes(), digest_size=16).hexdigest()
    assert marker.read_text() == want
