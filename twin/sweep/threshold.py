"""The clunk threshold: the released mass at which a clearance first separates, by bisection.

Releasing a larger mass unloads the driveline harder, so (on the rig) separation is monotone in
the mass: below the threshold the lashes stay closed, above it the clunk clearance opens. The
threshold is bracketed in [lo, hi] and halved until the bracket is narrower than ``tol_kg``; the
returned value is the bracket's upper end (the smallest mass seen to separate), NaN when [lo, hi]
does not bracket it. Nothing here does I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from twin.sweep.spec import SweepError


@dataclass(frozen=True)
class Bracket:
    lo_kg: float = 0.0
    hi_kg: float = 60.0
    tol_kg: float = 0.01

    def __post_init__(self) -> None:
        if not (0.0 <= self.lo_kg < self.hi_kg < math.inf and self.tol_kg > 0):
            raise SweepError(f"clunk threshold bracket {self.lo_kg}..{self.hi_kg} kg with "
                             f"tolerance {self.tol_kg} kg: need 0 <= lo < hi and tol > 0")


@dataclass(frozen=True)
class Threshold:
    """Result of a bisection: the bracket it ended on and the runs it took."""

    below_kg: float  # largest mass seen not to separate
    above_kg: float  # smallest mass seen to separate
    runs: int

    @property
    def mass_kg(self) -> float:
        return self.above_kg


def bisect_threshold(separates: Callable[[float], bool], bracket: Bracket = Bracket()
                     ) -> Threshold | None:
    """Bisection on ``separates(mass_kg)``; None when the bracket does not hold the threshold."""
    lo, hi = bracket.lo_kg, bracket.hi_kg
    runs = 2
    if separates(lo) or not separates(hi):
        return None
    while hi - lo > bracket.tol_kg:
        mid = 0.5 * (lo + hi)
        runs += 1
        if separates(mid):
            hi = mid
        else:
            lo = mid
    return Threshold(lo, hi, runs)
