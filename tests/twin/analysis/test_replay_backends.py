"""The replay's exact-solver backend: which one a replay picks, and that the pick changes
nothing but speed (the compiled and numpy loops agree to rounding)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.analysis.measured import load_measured
from twin.analysis.replay import NUMPY_LOOP_MAX_TESTS, pick_exact_backend, run_against_twin
from twin.analysis.testrun import TWIST_CHANNELS

RECORDINGS = Path(__file__).resolve().parents[3] / "recordings"


def test_few_single_run_tests_take_the_numpy_loop_and_the_rest_the_kernel() -> None:
    assert pick_exact_backend("mass-release-2", 1) == "numpy"
    assert pick_exact_backend("mass-release-1", NUMPY_LOOP_MAX_TESTS) == "numpy"
    assert pick_exact_backend("mass-release-2", NUMPY_LOOP_MAX_TESTS + 1) == "auto"
    assert pick_exact_backend("rocking", 1) == "auto"  # the hand fit solves 17 times


def test_the_backends_give_the_same_comparison() -> None:
    measured = load_measured(RECORDINGS / "mass-release-2.mcap")
    a = run_against_twin(measured, exact_backend="numpy")
    b = run_against_twin(measured, exact_backend="numba")
    assert a.setup["solver"] == b.setup["solver"] == "exact"
    # the loops' tested agreement (tests/twin/solvers/test_exact_backends.py): theta to 1e-8
    # rad absolute, event times to 1e-9 s; the twist is ~1e-2 rad
    for ch in TWIST_CHANNELS:
        np.testing.assert_allclose(a.simulated_rad[ch], b.simulated_rad[ch], rtol=0, atol=1e-8)
    assert [(i.element, i.side) for i in a.impacts] == [(i.element, i.side) for i in b.impacts]
    # recorded times in integer ns: 1e-9 s apart at most, plus the rounding to ns
    np.testing.assert_allclose([i.t_ns for i in a.impacts], [i.t_ns for i in b.impacts],
                               rtol=0, atol=2)
    ca, cb = a.comparison, b.comparison
    assert ca is not None and cb is not None
    for ch in TWIST_CHANNELS:
        assert ca.channels[ch].nrmse["1.0"] == pytest.approx(cb.channels[ch].nrmse["1.0"],
                                                             rel=1e-6)
    assert ca.first_mode is not None and cb.first_mode is not None
    sa, sb = ca.first_mode.simulated, cb.first_mode.simulated
    assert sa is not None and sb is not None
    assert sa.mean_hz == pytest.approx(sb.mean_hz, rel=1e-6)
    assert ca.lash is not None and cb.lash is not None and ca.lash.simulated is not None
    assert cb.lash.simulated is not None
    assert ca.lash.simulated.count == cb.lash.simulated.count
