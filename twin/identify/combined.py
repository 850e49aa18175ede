"""Combinations of fitted values that the recordings fix better than the values themselves.

The parking pawl and the final drive sit in series, with little inertia between them: a test
that swings the driveline through both (a rocking test) fixes the free play the hubs see, their
sum, far more sharply than the split. On the bench (``bench/identify.py`` S), with every other
value the emulated rig's own and its own state at the hands-off, a pawl lash 20 % short beside a
final drive 30 % long fits the rig within 0.01 of the true lashes' NRMSE, and keeps the sum at the
ring gear to 0.3 %. So the sum is reported, with its standard error, next to the two values
(:func:`combined_values`); it is not a key of the parameter file. No I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.identify.params import GROUPS, FreeParameter
from twin.identify.results import FittedValue

FloatArray = NDArray[np.float64]

PAWL_LASH, FINAL_DRIVE_LASH = GROUPS["lash"]  # the core file's two lashes
LASH_AT_RING = "lash.pawl_and_final_drive_at_ring_deg"
SPLIT_WARNING = (
    f"{PAWL_LASH} and {FINAL_DRIVE_LASH}: the recordings fix their sum at the ring gear "
    f"({LASH_AT_RING}) far better than the split between them; on emulated rigs with a known "
    "truth the split came out 30-50 % off while the twist fitted well and the sum was within "
    "4-20 %: hold one at a measured value (--set, e.g. from a dial-gauge lash check) if the "
    "split matters")


def pawl_at_ring_deg(doc: dict[str, Any], pawl_lash_m: float) -> float:
    """A pawl lash (m at the pawl's radius) as degrees of the final drive's ring gear: the
    transmission ring turns with the pinion, which turns the ring ``final_drive_ratio`` times
    slower."""
    geo = doc["geometry"]
    return math.degrees(pawl_lash_m / float(geo["parking_pawl_radius_m"])) / float(
        geo["final_drive_ratio"])


def combined_values(params: Sequence[FreeParameter], u_hat: FloatArray, cov_u: FloatArray,
                    fitted: Sequence[FittedValue], doc: dict[str, Any]
                    ) -> tuple[FittedValue, ...]:
    """The lash at the ring gear, pawl plus final drive (:data:`LASH_AT_RING`), when both are
    among the fitted values (else empty). ``u_hat`` (p,) and ``cov_u`` (p, p): the fitted
    coordinates (:meth:`FreeParameter.to_u`) and their covariance; ``fitted``: the values, in
    the order of ``params``; ``doc``: the start file (its geometry)."""
    names = [p.name for p in params]
    if PAWL_LASH not in names or FINAL_DRIVE_LASH not in names:
        return ()
    ip, i_fd = names.index(PAWL_LASH), names.index(FINAL_DRIVE_LASH)
    pawl, fd = fitted[ip], fitted[i_fd]
    per_m = pawl_at_ring_deg(doc, 1.0)  # the sum is linear in both lashes
    both = [ip, i_fd]
    # d sum / d u: d sum / d value times d value / d u (the value itself, log coordinates)
    grad = np.array([d * (params[i].from_u(float(u_hat[i])) if params[i].log else 1.0)
                     for i, d in zip(both, (per_m, 1.0), strict=True)])
    block = np.asarray(cov_u, dtype=float)[np.ix_(both, both)]
    var = float(grad @ block @ grad) if np.all(np.isfinite(block)) else math.inf
    return (FittedValue(LASH_AT_RING, "lash", per_m * pawl.start + fd.start,
                        per_m * pawl.value + fd.value, math.sqrt(max(var, 0.0)),
                        tuple(dict.fromkeys((*pawl.informed_by, *fd.informed_by)))),)


def split_warnings(combined: Sequence[FittedValue]) -> tuple[str, ...]:
    """The warning that goes with a reported lash sum (:data:`SPLIT_WARNING`): the two values
    it adds up are fitted, and only the sum is well fixed."""
    return (SPLIT_WARNING,) if any(v.name == LASH_AT_RING for v in combined) else ()
