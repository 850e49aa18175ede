"""Speed and accuracy of the twin's solvers on experiment II, side by side in one run.

Experiment II (20 kg per side released, clunk at the pawl and the final drive) for 3 s on a 0.5 ms
output grid, with:

* the exact piecewise-linear solver (best of several runs; the regime factorisation, done once
  per model, is reported separately);
* scipy Radau, BDF and LSODA with max_step 1e-4 s (the paper's setting) at rtol 1e-6;
* Radau at rtol 1e-10 as the reference for the error columns.

Errors are the maximum absolute deviation of the axle and output-shaft twists from the reference,
relative to the peak of that twist. Impacts: the number found, and the largest time offset of the
exact solver's impacts against the reference's (same order). Then a batch of 1000 parameter
variants (masses 15-25 kg per side, T_M +-10 %) through one ExactSolver, so the regime matrices
are reused. Everything runs on one core (BLAS threads pinned to 1 before numpy loads).

Usage: ``python bench/twin_speed.py [--quick]`` (--quick: 100 variants, no rtol 1e-10 Radau
reference; BDF and LSODA still run).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import numpy as np  # noqa: E402

from twin.experiments.registry import build_experiment  # noqa: E402
from twin.powertrain.models import get_model  # noqa: E402
from twin.solvers.exact.solver import ExactSolver  # noqa: E402
from twin.solvers.integrate import SimulationResult, output_grid, result_from_raw, solve  # noqa: E402

DURATION_S = 3.0
DT_S = 5e-4
CHANNELS = ("twist_axle_left", "twist_axle_right", "twist_output_shaft")


def _errors(res: SimulationResult, ref: SimulationResult) -> list[float]:
    out = []
    for ch in CHANNELS:
        peak = float(np.abs(ref.channels[ch]).max())
        out.append(float(np.abs(res.channels[ch] - ref.channels[ch]).max()) / peak)
    return out


def _impact_offset(res: SimulationResult, ref: SimulationResult) -> float:
    n = min(len(res.impacts), len(ref.impacts))
    if n == 0:
        return float("nan")
    same = [a.element == b.element and a.side == b.side
            for a, b in zip(res.impacts[:n], ref.impacts[:n], strict=True)]
    if not all(same):
        return float("inf")
    return max(abs(a.t_s - b.t_s) for a, b in zip(res.impacts[:n], ref.impacts[:n], strict=True))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller batch, no tight reference")
    ap.add_argument("--repeat", type=int, default=7, help="exact-solver repeats (best of)")
    ap.add_argument("--backend", choices=("auto", "numba", "numpy"), default="auto",
                    help="exact solver loop: compiled (numba) or pure numpy (default: auto)")
    args = ap.parse_args()
    _WORKER["backend"] = args.backend

    system = get_model("rig")
    setup = build_experiment("mass-release-2", system, duration_s=DURATION_S)
    t = output_grid(DURATION_S, DT_S)

    t0 = time.perf_counter()
    ExactSolver(system, args.backend)  # first use also loads the compiled kernel (numba)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    exact = ExactSolver(system, args.backend)
    setup_s = time.perf_counter() - t0
    inp = setup.to_inputs()
    assert inp.state0 is not None
    walls = []
    for _ in range(args.repeat):
        raw = exact.run(inp.theta0_rad, inp.omega0_rad_per_s, inp.state0, inp.schedule_t_s,
                        inp.schedule_torque_nm, t, DURATION_S)
        walls.append(raw.wall_s)
    # The timed runs' own output (chosen backend), wrapped like solve() does.
    res_exact = result_from_raw(system, "exact", t, raw)
    rows: list[tuple[str, float, SimulationResult]] = [("exact", min(walls), res_exact)]
    for name in ("radau", "bdf", "lsoda"):
        r = solve(system, setup, solver=name, dt_s=DT_S, max_step_s=1e-4, rtol=1e-6, atol=1e-10)
        rows.append((f"{name} rtol1e-6", r.solve_wall_s, r))
        print(f"  ... {name} done in {r.solve_wall_s:.1f} s", flush=True)
    if args.quick:
        ref = rows[1][2]
        ref_name = "radau rtol 1e-6 (quick)"
    else:
        ref = solve(system, setup, solver="radau", dt_s=DT_S, max_step_s=1e-4, rtol=1e-10,
                    atol=1e-12)
        rows.append(("radau rtol1e-10", ref.solve_wall_s, ref))
        ref_name = "radau rtol 1e-10, atol 1e-12, max_step 1e-4"

    bdf_wall = rows[2][1]
    print(f"experiment II, {DURATION_S:g} s, output every {DT_S * 1e3:g} ms "
          f"({t.size} samples), one core; reference: {ref_name}")
    print(f"exact solver ({exact.backend} backend): regime factorisation {setup_s * 1e3:.1f} ms "
          f"once per model ({len(exact._cache)} contact states; first use in a process "
          f"{first_s * 1e3:.0f} ms incl. loading the kernel), runs best of {args.repeat} "
          f"(median {np.median(walls) * 1e3:.2f} ms)")
    head = (f"{'solver':<17}{'wall s':>10}{'x real':>9}{'BDF/this':>10}"
            f"{'err axL':>10}{'err axR':>10}{'err OS':>10}{'impacts':>9}{'max dt imp s':>14}")
    print(head)
    print("-" * len(head))
    for name, wall, r in rows:
        e = _errors(r, ref)
        print(f"{name:<17}{wall:>10.4f}{DURATION_S / wall:>9.0f}{bdf_wall / wall:>10.1f}"
              f"{e[0]:>10.2e}{e[1]:>10.2e}{e[2]:>10.2e}{len(r.impacts):>9d}"
              f"{_impact_offset(r, ref):>14.2e}", flush=True)

    # Batch of parameter variants through one solver (regime matrices reused).
    n_var = 100 if args.quick else 1000
    rng = np.random.default_rng(1)
    load = system.load
    assert load is not None  # the rig model
    variants = np.column_stack([
        rng.uniform(15.0, 25.0, size=(n_var, 2)),
        load.mean_load_torque_nm * rng.uniform(0.9, 1.1, size=n_var),
    ])
    t0 = time.perf_counter()
    n_imp, integ = _batch(variants)
    batch = time.perf_counter() - t0
    print(f"batch, 1 core: {n_var} variants of experiment II (masses 15-25 kg, T_M +-10 %) in "
          f"{batch:.2f} s total ({integ:.2f} s integrating, {batch / n_var * 1e3:.1f} ms per "
          f"variant incl. equilibrium), {n_imp / n_var:.1f} impacts per variant on average")
    workers = 2
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers) as pool:
        parts = list(pool.map(_batch, np.array_split(variants, 4 * workers)))
    batch2 = time.perf_counter() - t0
    print(f"batch, {workers} processes: {n_var} variants in {batch2:.2f} s "
          f"({sum(p[0] for p in parts) / n_var:.1f} impacts per variant)")
    return 0


_WORKER: dict[str, object] = {}


def _batch(variants: np.ndarray) -> tuple[int, float]:
    """Run experiment II for rows (mass_left, mass_right, T_M); one ExactSolver per process."""
    if "solver" not in _WORKER:
        _WORKER["system"] = get_model("rig")
        _WORKER["solver"] = ExactSolver(
            _WORKER["system"], str(_WORKER.get("backend", "auto"))  # type: ignore[arg-type]
        )
    system = _WORKER["system"]
    solver = _WORKER["solver"]
    assert isinstance(solver, ExactSolver)
    t = output_grid(DURATION_S, DT_S)
    n_imp, integ = 0, 0.0
    for m_l, m_r, t_m in variants:
        s = build_experiment("mass-release-2", system, mass_left_kg=m_l,  # type: ignore[arg-type]
                             mass_right_kg=m_r, mean_load_torque_nm=t_m)
        raw = solver.run(s.theta0_rad, s.omega0_rad_per_s, s.state0, s.schedule_t_s,
                         s.schedule_torque_nm, t, DURATION_S)
        integ += raw.wall_s
        n_imp += sum(1 for e in raw.events if e.new_side != 0)
    return n_imp, integ


if __name__ == "__main__":
    raise SystemExit(main())
