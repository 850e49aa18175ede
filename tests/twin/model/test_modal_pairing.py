"""Pairing undamped modes with state-space eigenvalues: the shortcut for a clear MAC matrix
and scipy's assignment solver give the same pairs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from twin.model.modal import _best_assignment


@pytest.mark.parametrize("seed", range(20))
def test_the_pairing_is_the_optimal_assignment(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows = int(rng.integers(1, 8))
    cols = rows + int(rng.integers(0, 3))
    # a MAC-like matrix: near one on a permuted diagonal (clear pairs) in half the cases,
    # else crowded rows where the best columns collide and the solver must decide
    score = rng.uniform(0.0, 0.3, (rows, cols))
    if seed % 2 == 0:
        score[np.arange(rows), rng.permutation(cols)[:rows]] = rng.uniform(0.8, 1.0, rows)
    else:
        score[:, 0] += 0.9
    r, c = _best_assignment(score)
    r_ref, c_ref = linear_sum_assignment(-score)
    np.testing.assert_array_equal(r, r_ref)
    np.testing.assert_array_equal(c, c_ref)


def test_a_tie_goes_to_the_solver() -> None:
    # two equally good columns for row 0: no strict maximum, so the solver's choice is kept
    score = np.array([[0.9, 0.9, 0.1], [0.2, 0.1, 0.95]])
    r, c = _best_assignment(score)
    r_ref, c_ref = linear_sum_assignment(-score)
    np.testing.assert_array_equal(c, c_ref)
    assert r.tolist() == r_ref.tolist() == [0, 1]
