"""Sweep specifications: ranges, grids, Latin-hypercube samples, chunks."""

from __future__ import annotations

import numpy as np
import pytest

from twin.sweep.spec import SweepError, build_cases, chunks, parse_range


def test_ranges_parse_to_their_values() -> None:
    assert parse_range("mass_kg=5:25:5").values == (5.0, 10.0, 15.0, 20.0, 25.0)
    assert parse_range("lash_scale.parking_pawl=0.5,1,2").values == (0.5, 1.0, 2.0)
    assert parse_range("clearance.parking_pawl_lash_m=0.004").values == (0.004,)
    assert parse_range("mass_kg=5:25", bounds=True).values == (5.0, 25.0)


@pytest.mark.parametrize("text", ["mass_kg", "=1:2:3", "mass_kg=1:2", "mass_kg=1:2:0",
                                  "mass_kg=a,b", "mass_kg=1,1", "mass_kg=1:inf:3"])
def test_bad_ranges_are_refused_naming_the_option(text: str) -> None:
    with pytest.raises(SweepError, match="--grid"):
        parse_range(text)


def test_a_grid_is_every_combination_last_parameter_fastest() -> None:
    cases = build_cases([parse_range("a=1,2"), parse_range("b=10,20,30")])
    assert [c.index for c in cases] == list(range(6))
    assert [c.as_dict() for c in cases[:4]] == [
        {"a": 1.0, "b": 10.0}, {"a": 1.0, "b": 20.0}, {"a": 1.0, "b": 30.0},
        {"a": 2.0, "b": 10.0}]


def test_latin_hypercube_samples_fill_every_stratum_once_and_are_seeded() -> None:
    n = 50
    ranges = [parse_range("mass_kg=5:25", bounds=True), parse_range("x=-1:1", bounds=True)]
    cases = build_cases(ranges, "lhs", n, seed=3)
    pts = np.array([[v for _, v in c.values] for c in cases])
    for k, (lo, hi) in enumerate([(5.0, 25.0), (-1.0, 1.0)]):
        strata = np.floor((pts[:, k] - lo) / (hi - lo) * n).astype(int)
        assert sorted(strata.tolist()) == list(range(n))  # the defining LHS property
    assert build_cases(ranges, "lhs", n, seed=3) == cases
    assert build_cases(ranges, "lhs", n, seed=4) != cases


def test_inconsistent_specifications_are_refused() -> None:
    r = [parse_range("a=1,2")]
    with pytest.raises(SweepError, match="samples"):
        build_cases(r, "grid", samples=3)
    with pytest.raises(SweepError, match="samples"):
        build_cases(r, "lhs")
    with pytest.raises(SweepError, match="twice"):
        build_cases([*r, *r])
    with pytest.raises(SweepError, match="at least one"):
        build_cases([])


def test_chunks_cover_the_cases_in_order() -> None:
    cases = build_cases([parse_range("a=1:10:10")])
    parts = chunks(cases, 4)
    assert [len(p) for p in parts] == [4, 4, 2]
    assert [c for p in parts for c in p] == cases
