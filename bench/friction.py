"""Dry friction in the twin: exact solver against Radau with the regularised law.

Experiment I (5 kg per side) with Coulomb friction on both tyres (``--torque`` N m each, stiction
equal to it, so the regularised tanh law converges to the same model as its band narrows). Prints
the exact solver's wall time per solve for both of its loops (numpy and compiled numba), on a
new solver (its regimes built during the run, as when every solve has other parameters, e.g.
identification) and on a reused one (regimes cached), best of ``--repeat``; its stick/slip
switches; and for each band width the Radau wall time and the largest twist deviation relative to
the twist's peak; the deviation should shrink about in proportion to the band. Then the
per-cycle damping ratio of the left axle twist (figure 19) with friction in place of most of the
inertial damping: rising cycle by cycle with friction, flat without. One core.

Usage: ``python bench/friction.py [--duration 0.7] [--torque 4] [--bands 1e-4,3e-5] [--repeat 5]``
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from twin.analysis.cycles import simulated_cycles  # noqa: E402
from twin.experiments.registry import build_experiment  # noqa: E402
from twin.model.paramfile import DEFAULT_RIG_PARAMS, params_from_mapping, read_toml  # noqa: E402
from twin.model.rig import build_rig  # noqa: E402
from twin.model.system import System  # noqa: E402
from twin.solvers.exact.solver import ExactSolver  # noqa: E402
from twin.solvers.integrate import solve  # noqa: E402

CHANNELS = ("twist_axle_left", "twist_axle_right", "twist_output_shaft")


def _time_per_solve(rig: System, setup: object, backend: str, repeat: int) -> tuple[float, float]:
    """Best wall times (s) of one solve on a new ExactSolver and on a reused one."""
    solve(rig, setup, dt_s=5e-4, exact_solver=ExactSolver(rig, backend))  # loads the kernel
    fresh, reused = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        ex = ExactSolver(rig, backend)
        solve(rig, setup, dt_s=5e-4, exact_solver=ex)
        fresh.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        solve(rig, setup, dt_s=5e-4, exact_solver=ex)
        reused.append(time.perf_counter() - t0)
    return min(fresh), min(reused)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=0.7)
    ap.add_argument("--torque", type=float, default=4.0, help="friction torque per tyre, N m")
    ap.add_argument("--bands", default="1e-4,3e-5", help="regularisation widths, rad/s")
    ap.add_argument("--repeat", type=int, default=5, help="timed solves per loop (best of)")
    args = ap.parse_args()
    data = read_toml(DEFAULT_RIG_PARAMS)
    data["friction"] = [{"coordinate": f"tyre_{s}", "torque_nm": args.torque}
                        for s in ("left", "right")]
    rig = build_rig(params_from_mapping(data, "bench"))
    setup = build_experiment("mass-release-1", rig, duration_s=args.duration)
    a = solve(rig, setup, dt_s=5e-4)
    print(f"experiment I, {args.duration} s, tyre friction {args.torque} N m each, "
          f"{len(a.friction_t_s) - 1} stick/slip switches")
    for backend in ("numpy", "numba"):
        fresh, reused = _time_per_solve(rig, setup, backend, args.repeat)
        print(f"exact, {backend} loop: {fresh * 1e3:.1f} ms per solve on a new solver "
              f"(regimes built), {reused * 1e3:.2f} ms reusing it")
    for band in (float(b) for b in args.bands.split(",")):
        t0 = time.perf_counter()
        b = solve(rig, setup, solver="radau", dt_s=5e-4, max_step_s=1e-3, rtol=1e-8,
                  atol=1e-12, friction_band_rad_per_s=band)
        err = [float(np.abs(a.channels[c] - b.channels[c]).max()
                     / np.abs(b.channels[c]).max()) for c in CHANNELS]
        print(f"radau band {band:.0e} rad/s: {time.perf_counter() - t0:.1f} s, twist error "
              + ", ".join(f"{e:.2e}" for e in err))
    # Figure 19: friction in place of most of the inertial damping (50 instead of 200 N m s/rad
    # per tyre), 3 s of experiment I.
    for torque in (0.0, 0.3, 0.6):
        d2 = read_toml(DEFAULT_RIG_PARAMS)
        d2["damping"]["tyre_inertial_each_nms_per_rad"] = 50.0
        d2["friction"] = [{"coordinate": f"tyre_{s}", "torque_nm": torque}
                          for s in ("left", "right")]
        model = build_rig(params_from_mapping(d2, "bench"))
        res = solve(model, build_experiment("mass-release-1", model, duration_s=3.0), dt_s=5e-4)
        fit = simulated_cycles(res, "twist_axle_left", system=model, lowpass_hz=5.0)
        zs = ", ".join(f"{z * 100:.1f}" for z in fit.cycle_damping_ratio)
        print(f"per-cycle damping, inertial 50 N m s/rad, friction {torque} N m: {zs} %")

if __name__ == "__main__":
    main()
