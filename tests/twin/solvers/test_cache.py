"""The exact-solver cache behind solve(): bit-for-bit results, bounded, keyed on the model."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest

from twin.experiments.registry import build_experiment
from twin.model.system import System
from twin.powertrain.models import get_model
from twin.solvers import cache
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import SimulationResult, solve

DURATION_S = 0.8  # experiment II separates at ~0.3 s and re-impacts: events within the run


@pytest.fixture(scope="module")
def rig() -> System:
    return get_model("rig")


@pytest.fixture
def fresh() -> Iterator[None]:
    cache.clear()
    yield
    cache.set_maxsize(cache.DEFAULT_MAXSIZE)
    cache.clear()


def _lash(system: System, scale: float) -> System:
    cl = tuple(dataclasses.replace(c, lash_m=c.lash_m * scale) for c in system.clearances)
    return dataclasses.replace(system, clearances=cl)


def _run(system: System) -> SimulationResult:
    return solve(system, build_experiment("mass-release-2", system, duration_s=DURATION_S))


def _same(a: SimulationResult, b: SimulationResult) -> None:
    np.testing.assert_array_equal(a.theta_rad, b.theta_rad)
    np.testing.assert_array_equal(a.omega_rad_per_s, b.omega_rad_per_s)
    np.testing.assert_array_equal(a.state_t_s, b.state_t_s)
    assert a.events == b.events


def test_cached_solve_is_bit_for_bit_the_uncached_one(rig: System, fresh: None) -> None:
    setup = build_experiment("mass-release-2", rig, duration_s=DURATION_S)
    uncached = solve(rig, setup, exact_solver=ExactSolver(rig))
    first = solve(rig, setup)
    again = solve(rig, setup)
    assert cache.cache_info().hits == 1 and cache.cache_info().misses == 1
    assert len(uncached.impacts) > 0  # the comparison covers impacts and separations
    _same(uncached, first)
    _same(uncached, again)
    assert again.factorisation_s == 0.0 and again.kernel_load_s == 0.0
    assert first.factorisation_s > 0.0


def test_an_equal_model_rebuilt_hits_and_a_changed_parameter_misses(rig: System,
                                                                    fresh: None) -> None:
    _run(rig)
    _run(get_model("rig"))  # another object, the same matrices
    assert cache.cache_info().misses == 1
    _run(_lash(rig, 1.5))
    stiffer = dataclasses.replace(rig, stiffness_nm_per_rad=rig.stiffness_nm_per_rad * 1.01)
    _run(stiffer)
    assert cache.cache_info().misses == 3
    # metadata the solver never reads does not split the cache
    assert cache.system_key(dataclasses.replace(rig, params_path="elsewhere.toml")) == \
        cache.system_key(rig)


def test_the_cache_is_bounded_least_recently_used_out(rig: System, fresh: None) -> None:
    cache.set_maxsize(2)
    a, b, c = rig, _lash(rig, 0.5), _lash(rig, 2.0)
    for s in (a, b, a, c):  # c evicts b (a was used more recently)
        _run(s)
    info = cache.cache_info()
    assert info.size == 2 and info.misses == 3 and info.hits == 1
    _run(a)
    assert cache.cache_info().hits == 2
    _run(b)
    assert cache.cache_info().misses == 4
    cache.set_maxsize(0)
    assert cache.cache_info().size == 0
