"""Sweep specifications: parameter ranges, full grids and Latin-hypercube samples, as cases.

A parameter is named as the sweep applies it (:mod:`twin.sweep.apply`): a dotted parameter-file
key (``clearance.parking_pawl_lash_m``), a named scale (``lash_scale``,
``lash_scale.parking_pawl``) or an experiment field (``mass_kg``, ``mean_load_torque_nm``). A
range is ``name=lo:hi:n`` (n values, ends included), ``name=v1,v2,...`` or ``name=v``. The cases
are numbered in a fixed order (grids: the last parameter varies fastest; samples: the sampler's
order), so a sweep rebuilt from the same specification has the same cases (resuming relies on it).
Nothing here does I/O.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from twin.errors import TwinError

METHODS = ("grid", "lhs")
MAX_CASES = 10_000_000


class SweepError(TwinError):
    """A sweep specification or run that cannot go ahead."""


@dataclass(frozen=True)
class ParamRange:
    """One swept parameter: the grid values, or the bounds of its samples (lo, hi)."""

    name: str
    values: tuple[float, ...]

    @property
    def lo(self) -> float:
        return min(self.values)

    @property
    def hi(self) -> float:
        return max(self.values)


@dataclass(frozen=True)
class Case:
    """One case of a sweep: its number and the value of every swept parameter."""

    index: int
    values: tuple[tuple[str, float], ...]

    def as_dict(self) -> dict[str, float]:
        return dict(self.values)


def parse_range(text: str, bounds: bool = False) -> ParamRange:
    """``name=lo:hi:n``, ``name=v1,v2,...`` or ``name=v`` (SweepError naming the problem).

    ``bounds`` (Latin-hypercube sampling): ``name=lo:hi`` is accepted and only lo, hi matter.
    """
    name, sep, rhs = text.partition("=")
    name = name.strip()
    if not sep or not name or not rhs.strip():
        raise SweepError(f"--grid {text!r}: expected name=lo:hi:n or name=v1,v2,...")
    try:
        if ":" in rhs:
            parts = rhs.split(":")
            if bounds and len(parts) in (2, 3):
                lo, hi = float(parts[0]), float(parts[1])
                if not lo < hi:
                    raise ValueError("sampling bounds need lo < hi")
                parts = [parts[0], parts[1], "2"]
            if len(parts) != 3:
                raise ValueError("expected lo:hi:n")
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError("values must be finite")
            if n < 1 or (n == 1 and lo != hi):
                raise ValueError("n must be >= 2 (or 1 with lo == hi)")
            values = tuple(float(v) for v in np.linspace(lo, hi, n))
        else:
            values = tuple(float(v) for v in rhs.split(","))
    except ValueError as exc:
        raise SweepError(f"--grid {text!r}: {exc}") from exc
    if not all(math.isfinite(v) for v in values):
        raise SweepError(f"--grid {text!r}: values must be finite")
    if len(set(values)) != len(values):
        raise SweepError(f"--grid {text!r}: repeated values")
    return ParamRange(name, values)


def build_cases(ranges: list[ParamRange], method: str = "grid", samples: int | None = None,
                seed: int = 0) -> list[Case]:
    """The cases of a sweep.

    ``grid``: every combination of the ranges' values. ``lhs``: ``samples`` Latin-hypercube
    points (scipy.stats.qmc, seeded) scaled to each range's [lo, hi].
    """
    if not ranges:
        raise SweepError("a sweep needs at least one --grid parameter")
    names = [r.name for r in ranges]
    if len(set(names)) != len(names):
        raise SweepError(f"parameter given twice in {', '.join(names)}")
    if method not in METHODS:
        raise SweepError(f"--method {method!r}: choose from {', '.join(METHODS)}")
    if method == "grid":
        if samples is not None:
            raise SweepError("--samples is for --method lhs")
        n = math.prod(len(r.values) for r in ranges)
        if n > MAX_CASES:
            raise SweepError(f"the grid has {n} cases, more than {MAX_CASES}")
        combos = itertools.product(*(r.values for r in ranges))
        return [Case(i, tuple(zip(names, c, strict=True))) for i, c in enumerate(combos)]
    if samples is None or not 1 <= samples <= MAX_CASES:
        raise SweepError(f"--method lhs needs --samples between 1 and {MAX_CASES}")
    unit = qmc.LatinHypercube(d=len(ranges), rng=np.random.default_rng(seed)).random(samples)
    lo = np.array([r.lo for r in ranges])
    hi = np.array([r.hi for r in ranges])
    pts = qmc.scale(unit, lo, hi) if np.all(hi > lo) else lo + unit * (hi - lo)
    return [Case(i, tuple(zip(names, (float(v) for v in row), strict=True)))
            for i, row in enumerate(pts)]


def chunks(cases: list[Case], size: int) -> list[tuple[Case, ...]]:
    """Consecutive chunks of at most ``size`` cases (the unit of work of a worker)."""
    if size < 1:
        raise SweepError(f"chunk size {size} must be >= 1")
    return [tuple(cases[i:i + size]) for i in range(0, len(cases), size)]
