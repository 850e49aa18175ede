"""CPU per case of the compiled peaks-mode call alone (experiment II variants, one process),
with the safe-step count, for A/B runs of two worktrees; ``--dump`` writes every case's events
and peaks to an .npz for a bit-level comparison of two versions.

Usage: ``python bench/kernel_ab.py [--cases 200] [--repeat 5] [--dump out.npz]``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from twin.experiments.registry import ExperimentSetup, build_experiment_hinted  # noqa: E402
from twin.powertrain.models import get_model  # noqa: E402
from twin.solvers.exact.samples import PeakRun, peak_run  # noqa: E402
from twin.sweep.apply import split  # noqa: E402
from twin.sweep.metrics import MetricContext  # noqa: E402
from twin.sweep.sampling import KERNEL_METRICS, _PeakPlan, _plan  # noqa: E402
from twin.sweep.spec import build_cases, parse_range  # noqa: E402

DT_S = 5e-4


def _steps(plan: _PeakPlan, st: ExperimentSetup) -> int:
    """The safe steps the kernel took on one case (its info[4])."""
    solver = plan.solver
    assert solver is not None and solver._kernel is not None and solver._tables is not None
    kern, tables = solver._kernel, solver._tables
    n = solver.system.n_dof
    cap = 4096
    info = np.zeros(5)
    kern.run_peaks(tables, st.theta0_rad, st.omega0_rad_per_s,
                   solver._index[tuple(int(s) for s in st.state0)],
                   np.append(st.schedule_t_s[1:], math.inf),
                   np.ascontiguousarray(st.schedule_torque_nm, dtype=float), plan.t,
                   float(plan.dt_out_s), float(st.duration_s), cap, np.empty(cap),
                   np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64), np.empty(cap),
                   np.empty(2 * n), info, plan.out_c, plan.out_d, np.zeros(plan.out_c.shape[0]))
    return int(info[4])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--dump", default="")
    args = ap.parse_args()
    system = get_model("rig")
    ranges = [parse_range("mass_kg=15:25", bounds=True),
              parse_range("mean_load_torque_nm=27.37:33.45", bounds=True)]
    cases = build_cases(ranges, "lhs", args.cases, seed=1)
    setups, hint = [], None
    for c in cases:
        st = build_experiment_hinted("mass-release-2", system, hint, **split(c.as_dict())[2])
        hint = st.state0
        setups.append(st)
    ctx = MetricContext(system, setups[0].to_inputs())
    plan = _plan(system, setups[0].duration_s, DT_S, 0.01, ctx, "peak_twist" in KERNEL_METRICS,
                 True)
    solver = plan.solver
    assert solver is not None

    def one(st: ExperimentSetup) -> PeakRun | None:
        return peak_run(solver, st.theta0_rad, st.omega0_rad_per_s, st.state0,
                        st.schedule_t_s, st.schedule_torque_nm, plan.t, plan.dt_out_s,
                        st.duration_s, plan.out_c, plan.out_d)

    runs = [r for r in (one(st) for st in setups) if r is not None]  # warm
    steps = sum(_steps(plan, st) for st in setups)
    best = math.inf
    for _ in range(args.repeat):
        t0 = time.process_time()
        for st in setups:
            one(st)
        best = min(best, (time.process_time() - t0) / len(setups))
    n_ev = sum(r.event_t_s.size for r in runs)
    print(f"peaks-mode kernel call, {len(setups)} cases, best of {args.repeat}: "
          f"{best * 1e3:.3f} ms per case; {n_ev / len(runs):.1f} events, "
          f"{steps / len(runs):.1f} safe steps per case")
    if args.dump:
        data: dict[str, np.ndarray] = {}
        for i, r in enumerate(runs):
            data |= {f"t{i}": r.event_t_s, f"c{i}": r.event_clearance,
                     f"s{i}": r.event_new_side, f"p{i}": r.peaks}
        np.savez(args.dump, allow_pickle=False, **data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
