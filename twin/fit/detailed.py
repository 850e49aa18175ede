"""Fit the detailed model's inertias and stiffnesses to the paper's table 2 (detailed values).

The paper lists nine selected elastic modes of the detailed model in 2nd gear (spiders grounded)
with their shapes on ten coordinates. Each table mode is matched to one model mode by optimal
assignment on frequency distance and shape correlation (MAC over the ten coordinates), then a
bounded least-squares fit in log-parameters minimises the frequency errors, the shape
differences and a weak pull towards the typical starting values (so that the parameters stay
plausible). Geometry is not fitted: the radii carry table 1's ratios.

``python -m twin.fit.detailed`` prints the match; ``--write`` stores the fitted values in
the shipped ``twin/model/params/at_detailed.toml`` (comments kept).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares, linear_sum_assignment

from twin.model.modal import undamped_modes
from twin.model.system import FloatArray, System
from twin.powertrain.constraints import expand
from twin.powertrain.detailed import TABLE2_COORDINATES, build_detailed, load_detailed_params
from twin.powertrain.detailed_params import DEFAULT_DETAILED_PARAMS, DetailedParams
from twin.powertrain.gearsets import RAVIGNEAUX_COORDINATES

# Table 2, detailed model: (mode, Hz, shape on the TABLE2_COORDINATES rows in their order).
TABLE2_DETAILED: tuple[tuple[str, float, tuple[float, ...]], ...] = (
    ("driveline shuffle", 6.54, (1.00, 1.00, 0.97, 0.66, 0.64, 0.61, 0.18, 0.05, 0.05, -0.01)),
    ("axle left", 32.3, (-0.19, -0.09, -0.03, -0.02, 0.07, 0.18, 0.06, 0.24, 1.00, 0.00)),
    ("axle right", 33.2, (-0.13, -0.05, -0.01, 0.00, 0.06, 0.13, 0.04, 1.00, -0.25, 0.00)),
    ("transmission and driveline I", 142.0,
     (-0.08, 0.80, 1.00, 0.69, 0.84, 1.00, 0.29, -0.01, 0.00, 0.00)),
    ("transmission and driveline II", 250.0,
     (0.02, -0.54, -0.30, -0.18, 0.37, 1.00, 0.30, 0.00, 0.00, 0.00)),
    ("transmission II", 532.0, (0.00, -0.35, 1.00, 0.74, 0.39, -0.16, -0.06, 0.0, 0.0, 0.0)),
    ("propeller shaft I", 1404.0, (0.00, 0.00, -0.09, -0.04, 1.00, 0.07, -0.04, 0.0, 0.0, 0.0)),
    ("propeller shaft II", 1759.0, (0.00, 0.00, 0.06, 0.01, -0.83, 1.00, -0.22, 0.0, 0.0, 0.0)),
    ("transmission III", 2503.0, (0.00, -0.01, 1.00, -0.50, 0.13, -0.01, 0.00, 0.0, 0.0, 0.0)),
)  # fmt: skip

_TRANSMISSION = ("clutch_drum", "c1_hub", "c24_hub", "c3_drum", *RAVIGNEAUX_COORDINATES)
_PROPSHAFT = ("upper_uj", "propshaft_1", "propshaft_2", "propshaft_3", "propshaft_4", "fd_pinion")
# Where each table-2 mode keeps most (>= CHARACTER_SHARE) of its kinetic energy: the paper's
# names say which part vibrates; the ten printed rows alone cannot tell a propshaft mode from
# a side-gear mode that happens to move the pinion alike.
TABLE2_CHARACTER: dict[str, tuple[str, ...]] = {
    "driveline shuffle": ("turbine", *_TRANSMISSION),
    "axle left": ("hub_left",),
    "axle right": ("hub_right",),
    "transmission and driveline I": (*_TRANSMISSION, *_PROPSHAFT, "fd_ring"),
    "transmission and driveline II": (*_TRANSMISSION, *_PROPSHAFT, "fd_ring"),
    "transmission II": _TRANSMISSION,
    "propeller shaft I": _PROPSHAFT,
    "propeller shaft II": _PROPSHAFT,
    "transmission III": _TRANSMISSION,
}  # fmt: skip
CHARACTER_SHARE = 0.5

# Plausible range of every parameter the fit may move (geometry, counts and the rig's flywheels
# stay as they are, and so does the hypoid mesh at the paper's 5e8 N/m): parts of a mid-size RWD
# car with a 4-speed Ravigneaux AT.
RANGES: dict[str, tuple[float, float]] = {
    "inertia_turbine_kgm2": (0.03, 0.45),
    "inertia_clutch_drum_kgm2": (0.005, 0.05),
    "inertia_c1_hub_kgm2": (0.001, 0.01),
    "inertia_c24_hub_kgm2": (0.001, 0.01),
    "inertia_c3_drum_kgm2": (0.002, 0.02),
    "inertia_forward_sun_kgm2": (5e-4, 5e-3),
    "inertia_short_pinion_each_kgm2": (5e-6, 1e-4),
    "inertia_long_pinion_each_kgm2": (2e-5, 3e-4),
    "inertia_rear_sun_kgm2": (5e-4, 5e-3),
    "inertia_carrier_kgm2": (0.003, 0.03),
    "inertia_ring_gear_kgm2": (0.004, 0.03),
    "inertia_upper_uj_kgm2": (0.001, 0.01),
    "inertia_propshaft_tube_kgm2": (0.004, 0.03),
    "inertia_fd_pinion_kgm2": (0.001, 0.01),
    "inertia_fd_ring_kgm2": (0.02, 0.12),
    "inertia_spider_each_kgm2": (5e-5, 5e-4),
    "inertia_side_gear_each_kgm2": (3e-4, 1.5e-3),
    "inertia_hub_left_kgm2": (0.4, 1.0),
    "inertia_hub_right_kgm2": (0.4, 1.0),
    "inertia_tyre_each_kgm2": (0.3, 1.0),
    "stiffness_input_shaft_nm_per_rad": (5e3, 8e4),
    "stiffness_forward_sun_shaft_nm_per_rad": (1e4, 3e5),
    "stiffness_carrier_shaft_nm_per_rad": (1e4, 3e5),
    "stiffness_rear_sun_shaft_nm_per_rad": (1e4, 3e5),
    "stiffness_output_shaft_nm_per_rad": (2e4, 3e5),
    "stiffness_propshaft_front_uj_nm_per_rad": (5e4, 1e6),
    "stiffness_propshaft_tube_each_nm_per_rad": (5e4, 1e6),
    "stiffness_propshaft_rear_uj_nm_per_rad": (5e4, 1e6),
    "stiffness_axle_left_nm_per_rad": (4e3, 2e4),
    "stiffness_tyre_each_nm_per_rad": (8e3, 4e4),
    "stiffness_axle_right_nm_per_rad": (4e3, 2e4),
    "stiffness_flywheel_shaft_nm_per_rad": (2e5, 3e6),
    "stiffness_sun_short_pinion_mesh_n_per_m": (1e8, 2e9),
    "stiffness_short_long_pinion_mesh_n_per_m": (1e8, 2e9),
    "stiffness_long_pinion_rear_sun_mesh_n_per_m": (1e8, 2e9),
    "stiffness_long_pinion_ring_mesh_n_per_m": (1e8, 2e9),
    "stiffness_spider_mesh_n_per_m": (2e8, 1e9),
}
FREE_KEYS: tuple[str, ...] = tuple(RANGES)
_PRIOR_SIGMA = np.log(4.0)  # one sigma of the pull towards the starting value, in log units
_SHAPE_WEIGHT = 2.0
_FREQ_TOL = 0.0035  # relative frequency error that costs as much as one sigma of prior


@dataclass(frozen=True)
class Match:
    """One table-2 mode and the model mode assigned to it."""

    name: str
    table_hz: float
    model_hz: float
    mac: float
    energy_share: float  # kinetic energy share of the mode's TABLE2_CHARACTER coordinates
    model_index: int  # into the undamped modes, rigid first (the order of twin.model.modal)
    model_shape: tuple[float, ...]


def table_shape(system: System, shape: Sequence[float] | FloatArray) -> FloatArray:
    """A mode shape on the ten table-2 rows, largest entry +1, shape (10,)."""
    full = system.full_dof_names
    theta = expand(system, np.asarray(shape, dtype=float))
    sub = np.array([theta[full.index(c)] for c in TABLE2_COORDINATES.values()])
    return np.asarray(sub / sub[int(np.argmax(np.abs(sub)))], dtype=float)


def energy_share(system: System, shape: FloatArray, coordinates: Sequence[str]) -> float:
    """Kinetic-energy share of the (full) ``coordinates`` in a mode of ``system``.

    A joined coordinate counts when any of its members is listed.
    """
    full = system.full_dof_names
    tm = np.eye(system.n_dof) if system.reduction is None else system.reduction.transform
    rows = [full.index(c) for c in coordinates]
    mask = np.any(tm[rows, :] != 0.0, axis=0)
    ke = np.diag(system.inertia_kgm2) * np.asarray(shape, dtype=float) ** 2
    return float(ke[mask].sum() / ke.sum())


def _mac(a: FloatArray, b: FloatArray) -> float:
    return float((a @ b) ** 2 / ((a @ a) * (b @ b)))


def match_table2(system: System) -> list[Match]:
    """Assign each table-2 mode to a distinct elastic model mode (frequency and shape)."""
    w2, phi, _ = undamped_modes(system.inertia_kgm2, system.stiffness_nm_per_rad)
    elastic = [k for k in range(w2.size) if w2[k] > 0.0]
    hz = np.sqrt(w2[elastic]) / (2 * np.pi)
    shapes = [table_shape(system, phi[:, k]) for k in elastic]
    share = np.zeros((len(TABLE2_DETAILED), len(elastic)))
    cost = np.zeros_like(share)
    for r, (name, f_ref, ref) in enumerate(TABLE2_DETAILED):
        for c, k in enumerate(elastic):
            share[r, c] = energy_share(system, phi[:, k], TABLE2_CHARACTER[name])
            cost[r, c] = (abs(np.log(hz[c] / f_ref)) + (1.0 - _mac(np.array(ref), shapes[c]))
                          + max(CHARACTER_SHARE - share[r, c], 0.0))  # fmt: skip
    rows, cols = linear_sum_assignment(cost)
    out = []
    for r, c in zip(rows, cols, strict=True):
        name, f_ref, ref = TABLE2_DETAILED[r]
        out.append(Match(name, f_ref, float(hz[c]), _mac(np.array(ref), shapes[c]),
                         float(share[r, c]), elastic[c],
                         tuple(float(x) for x in shapes[c])))  # fmt: skip
    return out


def _with(p: DetailedParams, keys: Sequence[str], x: FloatArray) -> DetailedParams:
    changes: dict[str, Any] = {k: float(v) for k, v in zip(keys, np.exp(x), strict=True)}
    return dataclasses.replace(p, **changes)


def residuals(p: DetailedParams, keys: Sequence[str], x0: FloatArray, x: FloatArray) -> FloatArray:
    """Frequency, shape and prior residuals of the log-parameters ``x``, shape (n_res,)."""
    system = build_detailed(_with(p, keys, x), gear=2, spiders_grounded=True)
    res = []
    for m in match_table2(system):
        ref = np.array(next(t[2] for t in TABLE2_DETAILED if t[0] == m.name))
        res.append(np.log(m.model_hz / m.table_hz) / _FREQ_TOL)
        shape = np.array(m.model_shape)
        shape = shape if shape @ ref >= 0 else -shape
        res.extend(_SHAPE_WEIGHT * (shape - ref) / 0.1)
        res.append(max(CHARACTER_SHARE + 0.1 - m.energy_share, 0.0) / 0.02)
    res.extend((x - x0) / _PRIOR_SIGMA)
    return np.asarray(res, dtype=float)


def fit(p: DetailedParams, keys: Sequence[str] = FREE_KEYS, max_nfev: int = 400) -> DetailedParams:
    """Least-squares fit of ``keys`` (each within its plausible :data:`RANGES`) to table 2."""
    lo = np.log([RANGES[k][0] for k in keys])
    hi = np.log([RANGES[k][1] for k in keys])
    x0 = np.clip(np.log([getattr(p, k) for k in keys]), lo + 1e-9, hi - 1e-9)
    sol = least_squares(
        lambda x: residuals(p, keys, x0, x),
        x0,
        bounds=(lo, hi),
        x_scale=1.0,
        diff_step=1e-4,
        max_nfev=max_nfev,
    )
    return _with(p, keys, sol.x)


def write_params(path: Path, p: DetailedParams, keys: Sequence[str]) -> None:
    """Replace the values of ``keys`` in a parameter file, keeping layout and comments."""
    text = path.read_text(encoding="utf-8")
    for k in keys:
        section, key = k.split("_", 1)
        value = f"{getattr(p, k):.6g}"

        def put(m: re.Match[str], v: str = value) -> str:
            # keep the comment in its column: pad the new value to the old value's width
            if not m.group(3).endswith("#"):
                return f"{m.group(1)}{v}"
            width = len(m.group(2)) + len(m.group(3)) - 1
            return f"{m.group(1)}{v.ljust(width - 1)} #"

        pattern = rf"(?m)^({re.escape(key)}\s*=\s*)([^#\n]*?)(\s*#|\s*$)"
        text, n = re.subn(pattern, put, text, count=1)
        if n != 1:
            raise ValueError(f"{path}: key {section}.{key} not found")
    path.write_text(text, encoding="utf-8")


def report(system: System) -> str:
    lines = [f"{'mode':32s} {'paper Hz':>9s} {'model Hz':>9s} {'err %':>6s} {'MAC':>5s} "
             f"{'share':>5s}"]  # fmt: skip
    for m in match_table2(system):
        err = 100 * (m.model_hz / m.table_hz - 1)
        lines.append(f"{m.name:32s} {m.table_hz:9.1f} {m.model_hz:9.1f} {err:6.2f} {m.mac:5.2f} "
                     f"{m.energy_share:5.2f}")  # fmt: skip
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m twin.fit.detailed", description=__doc__)
    ap.add_argument("--params", type=Path, default=DEFAULT_DETAILED_PARAMS)
    ap.add_argument("--write", action="store_true", help="store the fitted values in --params")
    ap.add_argument("--max-nfev", type=int, default=400)
    args = ap.parse_args(argv)
    p0 = load_detailed_params(args.params)
    print("start:\n" + report(build_detailed(p0)))
    p = fit(p0, max_nfev=args.max_nfev)
    print("fitted:\n" + report(build_detailed(p)))
    for k in FREE_KEYS:
        print(f"  {k} = {getattr(p, k):.6g}   (start {getattr(p0, k):.6g})")
    if args.write:
        write_params(args.params, p, FREE_KEYS)
        print(f"wrote {args.params}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
