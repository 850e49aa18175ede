"""The lash at the ring gear reported next to the pawl and final-drive lashes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.identify.combined import (
    FINAL_DRIVE_LASH,
    LASH_AT_RING,
    PAWL_LASH,
    SPLIT_WARNING,
    combined_values,
    pawl_at_ring_deg,
    split_warnings,
)
from twin.identify.params import FreeParameter
from twin.identify.results import FittedValue
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml


def test_the_papers_pawl_lash_seen_at_the_ring_gear() -> None:
    # rig facts: 3.8 mm at the transmission ring's 60.5 mm radius is 3.6 deg (+-0.1 measured);
    # the ring of the final drive turns 3.45 times slower than the pinion
    doc = read_toml(DEFAULT_RIG_PARAMS)
    assert pawl_at_ring_deg(doc, 0.0038) == pytest.approx(3.6 / 3.45, abs=0.1 / 3.45)
    assert pawl_at_ring_deg(doc, 0.0038) == pytest.approx(
        math.degrees(0.0038 / 0.0605) / 3.45, rel=1e-12)


def _fit(pawl_m: float, fd_deg: float, sd_u: tuple[float, float], rho: float,
         ) -> tuple[list[FreeParameter], np.ndarray, np.ndarray, list[FittedValue]]:
    params = [FreeParameter("friction.torque_nm", "friction", 1.0, 0.01, 10.0),
              FreeParameter(PAWL_LASH, "lash", 0.0038, 1e-4, 0.02),
              FreeParameter(FINAL_DRIVE_LASH, "lash", 1.1, 0.05, 5.0)]
    u = np.log([2.0, pawl_m, fd_deg])
    sd = np.array([0.1, *sd_u])
    corr = np.eye(3)
    corr[1, 2] = corr[2, 1] = rho
    cov = corr * np.outer(sd, sd)
    fitted = [FittedValue(p.name, p.group, p.start, float(np.exp(x)), float(np.exp(x) * s),
                          ("rocking.mcap",)) for p, x, s in zip(params, u, sd, strict=True)]
    return params, u, cov, fitted


def test_sum_and_its_standard_error_from_the_covariance() -> None:
    doc = read_toml(DEFAULT_RIG_PARAMS)
    params, u, cov, fitted = _fit(0.0030, 1.4, (0.2, 0.15), -0.97)
    (lash,) = combined_values(params, u, cov, fitted, doc)
    per_m = pawl_at_ring_deg(doc, 1.0)
    assert lash.name == LASH_AT_RING
    assert lash.value == pytest.approx(per_m * 0.0030 + 1.4, rel=1e-12)
    assert lash.start == pytest.approx(per_m * 0.0038 + 1.1, rel=1e-12)
    # in value space: var(a x + y) = a^2 var x + var y + 2 a cov(x, y), the values' standard
    # errors being value times that of log(value)
    se_p, se_f = fitted[1].se * per_m, fitted[2].se
    expected = math.sqrt(se_p ** 2 + se_f ** 2 - 2 * 0.97 * se_p * se_f)
    assert lash.se == pytest.approx(expected, rel=1e-9)
    # the anticorrelated split: the sum far better known than either part at the ring
    assert lash.se < 0.5 * min(se_p, se_f)
    assert lash.informed_by == ("rocking.mcap",)


def test_nothing_without_both_lashes_and_no_error_without_information() -> None:
    doc = read_toml(DEFAULT_RIG_PARAMS)
    params, u, cov, fitted = _fit(0.0030, 1.4, (0.2, 0.15), 0.0)
    assert combined_values(params[:2], u[:2], cov[:2, :2], fitted[:2], doc) == ()
    cov[2, 2] = np.nan  # a lash the data carry no information on
    (lash,) = combined_values(params, u, cov, fitted, doc)
    assert lash.se == math.inf


def test_a_reported_sum_comes_with_the_split_warning() -> None:
    sum_ = FittedValue(LASH_AT_RING, "lash", 2.0, 2.1, 0.01, ("rocking.mcap",))
    other = FittedValue(PAWL_LASH, "lash", 0.0038, 0.004, 1e-4, ("rocking.mcap",))
    assert split_warnings((sum_,)) == (SPLIT_WARNING,)
    assert split_warnings((other,)) == () == split_warnings(())
    assert PAWL_LASH in SPLIT_WARNING and FINAL_DRIVE_LASH in SPLIT_WARNING
    assert "--set" in SPLIT_WARNING
