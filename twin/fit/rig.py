"""Fit the free rig parameters to the modal results reported in the paper (rig-facts section 2).

Run ``python -m twin.fit.rig`` to see targets vs achieved figures for the shipped parameter
file, ``python -m twin.fit.rig --write`` to refit and rewrite the free values in place (comments
and the fixed values stay untouched).

Free parameters and why they are free: the paper fixes the pawl and mesh stiffness, the lashes and
the vehicle mass, but not the hub and torsion-bar inertia, the half-shaft and tyre stiffnesses, the
tyre damping or the rolling radius. Those are fitted, within physically plausible bounds, to

* the first (shuffle) mode at 1.44 Hz,
* the axle modes at 17.1 / 17.6 Hz with the bar and electromagnet inertia on the hubs,
* the axle modes at about 32-33 Hz without it (mean 32.5 Hz),
* 5 % damping of both axle modes and 0.3 % on the first mode from tyre + small shaft damping,
* 14 % first-mode damping once the 400 N m s/rad inertial damping at the tyres is added.

The fit is a bounded ``scipy.optimize.least_squares`` on relative residuals of the modal figures,
with a weak pull towards the starting (typical) values so that the under-determined directions stay
at plausible numbers.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from twin.errors import TwinError
from twin.model.modal import ModalResult, modal_analysis
from twin.model.paramfile import RigParams
from twin.model.rig import build_rig, load_rig_params


@dataclass(frozen=True)
class Target:
    """A reported figure: name, value, tolerance used by the tests, and residual scale."""

    name: str
    value: float
    tolerance: float
    scale: float


# Frequencies in Hz (tolerance ±2 %), damping ratios as fractions (tolerance ±1.5 points).
TARGETS: tuple[Target, ...] = (
    Target("shuffle_hz", 1.44, 0.02 * 1.44, 1.44),
    Target("axle_left_hz", 17.1, 0.02 * 17.1, 17.1),
    Target("axle_right_hz", 17.6, 0.02 * 17.6, 17.6),
    Target("axle_no_bar_mean_hz", 32.5, 0.02 * 32.5, 32.5),
    Target("axle_left_damping", 0.05, 0.015, 0.05),
    Target("axle_right_damping", 0.05, 0.015, 0.05),
    Target("shuffle_damping_tyre_only", 0.003, 0.015, 0.003),
    Target("shuffle_damping_inertial", 0.14, 0.015, 0.14),
)

# (RigParams field, lower bound, upper bound): the plausible range of each free parameter.
FREE: tuple[tuple[str, float, float], ...] = (
    ("inertia_hub_kgm2", 0.3, 1.5),
    ("inertia_torsion_bar_kgm2", 0.5, 3.0),
    ("stiffness_axle_left_nm_per_rad", 4000.0, 30000.0),
    ("stiffness_axle_right_nm_per_rad", 4000.0, 30000.0),
    ("stiffness_tyre_nm_per_rad", 5000.0, 50000.0),
    ("damping_tyre_nms_per_rad", 1.0, 200.0),
    ("geometry_tyre_radius_m", 0.29, 0.34),
)

# The right half-shaft is the shorter one (offset differential), so it is stiffer by at least this
# factor. Without the bound the fit may make the axles identical and get the 17.1/17.6 split from
# the coupling through the differential alone; the two modes would then be an in-phase /
# anti-phase pair with equal hub amplitudes and "left"/"right" would mean nothing.
AXLE_RATIO_BOUNDS = (1.05, 1.5)

_PRIOR_WEIGHT = 1e-3


def modal_figures(params: RigParams) -> dict[str, float]:
    """The fitted figures of a parameter set (keys as in ``TARGETS``)."""
    with_bar = modal_analysis(build_rig(params))
    no_bar = modal_analysis(build_rig(params, with_bar=False))
    no_drag = replace(params, damping_tyre_inertial_each_nms_per_rad=0.0)
    tyre_only = modal_analysis(build_rig(no_drag))
    return {
        "shuffle_hz": with_bar.mode("shuffle").frequency_hz,
        "axle_left_hz": with_bar.mode("axle left").frequency_hz,
        "axle_right_hz": with_bar.mode("axle right").frequency_hz,
        "axle_no_bar_left_hz": no_bar.mode("axle left").frequency_hz,
        "axle_no_bar_right_hz": no_bar.mode("axle right").frequency_hz,
        "axle_no_bar_mean_hz": 0.5
        * (no_bar.mode("axle left").frequency_hz + no_bar.mode("axle right").frequency_hz),
        "axle_left_damping": with_bar.mode("axle left").damping_ratio,
        "axle_right_damping": with_bar.mode("axle right").damping_ratio,
        "shuffle_damping_tyre_only": tyre_only.mode("shuffle").damping_ratio,
        "shuffle_damping_inertial": with_bar.mode("shuffle").damping_ratio,
    }


_RIGHT = "stiffness_axle_right_nm_per_rad"
_LEFT = "stiffness_axle_left_nm_per_rad"


def _bounds() -> tuple[np.ndarray, np.ndarray]:
    lo = [AXLE_RATIO_BOUNDS[0] if n == _RIGHT else b for n, b, _ in FREE]
    hi = [AXLE_RATIO_BOUNDS[1] if n == _RIGHT else b for n, _, b in FREE]
    return np.array(lo), np.array(hi)


def _to_vector(params: RigParams) -> np.ndarray:
    """Free values; the right axle enters as its stiffness ratio to the left one."""
    x = [getattr(params, n) for n, _, _ in FREE]
    k = [n for n, _, _ in FREE].index(_RIGHT)
    x[k] = params.stiffness_axle_right_nm_per_rad / params.stiffness_axle_left_nm_per_rad
    return np.array(x)


def _with_free(params: RigParams, x: np.ndarray) -> RigParams:
    values: dict[str, Any] = {name: float(v) for (name, _, _), v in zip(FREE, x, strict=True)}
    values[_RIGHT] = values[_RIGHT] * values[_LEFT]
    return replace(params, **values)


def residuals(params: RigParams) -> np.ndarray:
    """Relative misfit of every target, shape (len(TARGETS),)."""
    try:
        fig = modal_figures(params)
    except TwinError:  # a mode lost its identity in a far corner of the box
        return np.full(len(TARGETS), 10.0)
    return np.array([(fig[t.name] - t.value) / t.scale for t in TARGETS])


def fit(start: RigParams) -> tuple[RigParams, float]:
    """Least-squares fit of the FREE parameters; returns the fitted set and the final cost."""
    x0 = _to_vector(start)
    lo, hi = _bounds()
    x0 = np.clip(x0, lo * (1 + 1e-9), hi * (1 - 1e-9))
    prior = np.log(x0)

    def fun(logx: np.ndarray) -> np.ndarray:
        r = residuals(_with_free(start, np.exp(logx)))
        return np.concatenate([r, _PRIOR_WEIGHT * (logx - prior)])

    sol = least_squares(
        fun, np.log(x0), bounds=(np.log(lo), np.log(hi)), x_scale=1.0, xtol=1e-12, ftol=1e-12
    )
    return _with_free(start, np.exp(sol.x)), float(sol.cost)


def _format(value: float) -> str:
    return f"{value:.6g}" if abs(value) < 1e5 else f"{value:.6e}"


def write_free_values(path: Path, params: RigParams) -> None:
    """Rewrite the FREE values in a parameter file in place, keeping every comment."""
    text = path.read_text(encoding="utf-8")
    section = ""
    out = []
    for line in text.splitlines(keepends=True):
        m = re.match(r"\s*\[(\w+)\]", line)
        if m:
            section = m.group(1)
        kv = re.match(r"(\s*\w+\s*=\s*)([^#\s]+)([ \t]*)(.*)", line, flags=re.DOTALL)
        if kv and not m:
            name = f"{section}_{kv.group(1).split('=')[0].strip()}"
            if any(name == f for f, _, _ in FREE):
                width = len(kv.group(1)) + len(kv.group(2)) + len(kv.group(3))
                head = kv.group(1) + _format(getattr(params, name))
                gap = max(width - len(head), 1) if kv.group(4).strip() else 0
                line = head + " " * gap + kv.group(4)
        out.append(line)
    path.write_text("".join(out), encoding="utf-8")


def report(params: RigParams) -> str:
    fig = modal_figures(params)
    lines = [f"{'figure':28s} {'target':>10s} {'model':>10s}  within tolerance"]
    for t in TARGETS:
        ok = abs(fig[t.name] - t.value) <= t.tolerance
        lines.append(f"{t.name:28s} {t.value:10.4g} {fig[t.name]:10.4g}  {'yes' if ok else 'NO'}")
    lines.append(
        f"{'axle modes without bar':28s} {'32-33':>10s} "
        f"{fig['axle_no_bar_left_hz']:.4g}/{fig['axle_no_bar_right_hz']:.4g}"
    )
    lines.append("")
    lines += [f"{name} = {_format(getattr(params, name))}" for name, _, _ in FREE]
    return "\n".join(lines)


def all_within_tolerance(params: RigParams) -> bool:
    fig = modal_figures(params)
    return all(abs(fig[t.name] - t.value) <= t.tolerance for t in TARGETS)


def _modal_table(result: ModalResult) -> str:
    return "\n".join(f"  {m.name:22s} {m.frequency_hz:10.3f} Hz" for m in result.modes)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m twin.fit.rig",
        description="Fit the free rig parameters to the paper's modal results and report them.",
    )
    ap.add_argument("--params", type=Path, default=None, help="parameter file (default: shipped)")
    ap.add_argument("--write", action="store_true", help="refit and rewrite the free values")
    args = ap.parse_args(argv)
    try:
        params = load_rig_params(args.params)
        if args.write:
            fitted, cost = fit(params)
            print(f"least-squares cost {cost:.3g}")
            write_free_values(Path(params.source_path), fitted)
            params = load_rig_params(params.source_path)
        print(report(params))
        print("\nmodes (bar on, contacts closed):")
        print(_modal_table(modal_analysis(build_rig(params))))
    except TwinError as exc:
        print(f"python -m twin.fit.rig: error: {exc}", file=sys.stderr)
        return 1
    return 0 if all_within_tolerance(params) else 1


if __name__ == "__main__":
    sys.exit(main())
