"""Sweep speed, side by side in one run: repeated solve() vs the raw integration, a batch of
experiment II variants on local processes, and the same batch through a Dask LocalCluster.

* ``solve()`` of experiment II (3 s, 0.5 ms output grid) repeated on one model: the factorisation
  comes from the cache (twin.solvers.cache), so a call costs the integration plus wrapping the
  result; against ``ExactSolver.run`` alone (best of ``--repeat``; target: within 1.5x);
* ``--cases`` Latin-hypercube variants of experiment II (mass 15-25 kg per side, mean load T_M
  +-10 %) through :func:`twin.sweep.driver.run_sweep` on ``--workers`` local processes, default
  metrics, into a Parquet table (target for 10,000 on 2 cores: <= 10 s); before it, the CPU per
  case in one process on the 0.5 ms grid against the coarse event grid with peak windows;
* the same cases through a ``distributed.LocalCluster`` with as many worker processes, started
  here (cluster start-up reported apart); the two tables are compared.

BLAS threads are pinned to 1. Usage: ``python bench/sweep.py [--cases 10000] [--workers 2]``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import resource  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from twin.experiments.registry import (  # noqa: E402
    ExperimentSetup,
    build_experiment,
    build_experiment_hinted,
)
from twin.powertrain.models import get_model  # noqa: E402
from twin.solvers import cache  # noqa: E402
from twin.solvers.integrate import output_grid, solve  # noqa: E402
from twin.sweep.apply import split  # noqa: E402
from twin.sweep.driver import run_sweep  # noqa: E402
from twin.sweep.metrics import MetricContext  # noqa: E402
from twin.sweep.runner import ChunkTask, SweepConfig, run_chunk  # noqa: E402
from twin.sweep.sampling import KERNEL_METRICS, kernel_metrics  # noqa: E402
from twin.sweep.spec import Case, build_cases, parse_range  # noqa: E402
from twin.sweep.table import read_table  # noqa: E402

DURATION_S = 3.0
DT_S = 5e-4


Row = tuple[str, str, str]  # figure, value, target


def _repeated_solve(repeat: int) -> list[Row]:
    system = get_model("rig")
    setup = build_experiment("mass-release-2", system, duration_s=DURATION_S)
    first = solve(system, setup, dt_s=DT_S)  # pays the kernel load and factorisation
    calls, raws = [], []
    exact, _ = cache.cached_solver(system)
    inp = setup.to_inputs()
    assert inp.state0 is not None
    t = output_grid(DURATION_S, DT_S)
    for _ in range(repeat):
        t0 = time.perf_counter()
        solve(system, setup, dt_s=DT_S)
        calls.append(time.perf_counter() - t0)
        raws.append(exact.run(inp.theta0_rad, inp.omega0_rad_per_s, inp.state0,
                              inp.schedule_t_s, inp.schedule_torque_nm, t, DURATION_S).wall_s)
    c, r = min(calls), min(raws)
    print(f"repeated solve(), experiment II {DURATION_S:g} s on a {DT_S * 1e3:g} ms grid, best "
          f"of {repeat}: {c * 1e3:.2f} ms per call vs {r * 1e3:.2f} ms raw integration = "
          f"{c / r:.2f}x (target <= 1.5x); one-off: kernel load {first.kernel_load_s:.2f} s, "
          f"factorisation {first.factorisation_s * 1e3:.1f} ms")
    return [("repeated solve() / raw integration", f"{c / r:.2f}x", "<= 1.5x"),
            ("one-off kernel load, factorisation",
             f"{first.kernel_load_s:.2f} s, {first.factorisation_s * 1e3:.0f} ms", "")]


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _parts(cases: list[Case]) -> dict[str, float]:
    """CPU per case (s) of the two parts of a kernel-mode case, best of 3: building it (the
    experiment and its static equilibrium) and the metrics' one compiled call."""
    system = get_model("rig")
    setups: list[ExperimentSetup] = []
    hint: tuple[int, ...] | None = None
    best = {"case build (experiment, equilibrium)": float("inf"),
            "kernel call and its metrics": float("inf")}
    for _ in range(3):
        t0 = time.process_time()
        setups = []
        for c in cases:
            over = split(c.as_dict())[2]
            setups.append(build_experiment_hinted("mass-release-2", system, hint, **over))
            hint = setups[-1].state0
        t1 = time.process_time()
        for st in setups:
            kernel_metrics(system, st, DT_S, 0.01, MetricContext(system, st.to_inputs()),
                           KERNEL_METRICS)
        t2 = time.process_time()
        best = {k: min(v, dt / len(cases)) for (k, v), dt in
                zip(best.items(), (t1 - t0, t2 - t1), strict=True)}
    return best


def _per_case(cases: list[Case]) -> list[Row]:
    """CPU per case in this process: one run on the 0.5 ms grid vs the coarse event grid with
    20 us peak windows (twin.sweep.sampling), all metrics and the event metrics alone."""
    events = ("impacts", "peak_closing_speed", "first_separation")
    configs = {
        "0.5 ms grid, all metrics": SweepConfig("mass-release-2", dt_s=DT_S, coarse_dt_s=None),
        "coarse grid + peak windows, all metrics": SweepConfig("mass-release-2", dt_s=DT_S,
                                                              kernel_peaks=False),
        "kernel peaks mode, all metrics": SweepConfig("mass-release-2", dt_s=DT_S),
        "coarse grid, event metrics": SweepConfig("mass-release-2", dt_s=DT_S, metrics=events),
    }
    for cfg in configs.values():
        run_chunk(ChunkTask(cfg, tuple(cases[:3])))  # warm the solver cache and the kernel
    best = dict.fromkeys(configs, float("inf"))
    for _ in range(3):  # interleaved, best of 3: the machine may be shared
        for name, cfg in configs.items():
            t0 = time.process_time()
            run_chunk(ChunkTask(cfg, tuple(cases)))
            best[name] = min(best[name], (time.process_time() - t0) / len(cases))
    print(f"CPU per case, one process, {len(cases)} cases, best of 3: " + "; ".join(
        f"{name} {v * 1e3:.2f} ms" for name, v in best.items()))
    parts = _parts(cases)
    print("of a kernel-mode case: " + "; ".join(f"{name} {v * 1e3:.2f} ms"
                                              for name, v in parts.items()))
    rows = [(f"CPU per case, {name}", f"{v * 1e3:.2f} ms",
             "<= 1.6 ms" if name.startswith("kernel peaks") else "")
            for name, v in best.items()]
    return rows + [(f"  of which {name}", f"{v * 1e3:.2f} ms", "") for name, v in parts.items()]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000, help="variants (default 10000)")
    ap.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    ap.add_argument("--repeat", type=int, default=20, help="solve() repeats (best of)")
    ap.add_argument("--no-dask", action="store_true", help="skip the LocalCluster run")
    args = ap.parse_args()

    load0 = os.getloadavg()
    rows = _repeated_solve(args.repeat)
    ranges = [parse_range("mass_kg=15:25", bounds=True),
              parse_range("mean_load_torque_nm=27.37:33.45", bounds=True)]
    cases = build_cases(ranges, "lhs", args.cases, seed=1)
    rows += _per_case(cases[:200])
    config = SweepConfig("mass-release-2", dt_s=DT_S)
    with tempfile.TemporaryDirectory() as tmp:
        local = Path(tmp) / "local.parquet"
        c0 = _children_cpu_s()
        s = run_sweep(config, cases, local, workers=args.workers)
        cpu = _children_cpu_s() - c0  # the pool's workers, reaped at its shutdown
        print(f"sweep, {args.workers} local processes: {s.ran} variants of experiment II in "
              f"{s.wall_s:.2f} s ({s.ran / s.wall_s:.0f} cases/s, incl. process start-up; "
              f"target for 10,000 on 2 cores <= 10 s), {s.failed} failed; worker CPU "
              f"{cpu:.1f} s = {cpu / max(s.ran, 1) * 1e3:.2f} ms per case incl. start-up")
        rows += [(f"{s.ran} cases, {args.workers} local processes, wall", f"{s.wall_s:.2f} s",
                  "<= 10 s" if s.ran == 10_000 else ""),
                 ("  worker CPU per case incl. start-up", f"{cpu / max(s.ran, 1) * 1e3:.2f} ms",
                  "<= 1.6 ms")]
        if args.no_dask:
            return _summary(rows, load0)
        try:  # lazy: optional extra
            import distributed
        except ImportError:
            print("dask: distributed not installed, skipped")
            return _summary(rows, load0)
        t0 = time.perf_counter()
        with distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1,
                                      processes=True, dashboard_address=None) as cluster:
            up = time.perf_counter() - t0
            remote = Path(tmp) / "dask.parquet"
            d = run_sweep(config, cases, remote, dask=cluster.scheduler_address)
        same = all(np.array_equal(a, b) for a, b in
                   zip(read_table(local).values(), read_table(remote).values(), strict=True))
        print(f"sweep, Dask LocalCluster of {args.workers} worker processes: {d.ran} variants "
              f"in {d.wall_s:.2f} s ({d.ran / d.wall_s:.0f} cases/s; cluster start-up "
              f"{up:.1f} s not included): {d.wall_s / s.wall_s:.2f}x the local processes' "
              f"time; tables identical: {same}")
        rows.append((f"{d.ran} cases, Dask LocalCluster of {args.workers}, wall",
                     f"{d.wall_s:.2f} s ({d.wall_s / s.wall_s:.2f}x local)",
                     f"tables identical: {same}"))
    return _summary(rows, load0)


def _summary(rows: list[Row], load0: tuple[float, float, float]) -> int:
    """The figures side by side, with the load average before and after (2 shared cores)."""
    w = max(len(r[0]) for r in rows)
    v = max(len(r[1]) for r in rows)
    print(f"\n{'figure':<{w}}  {'value':<{v}}  target")
    for name, value, target in rows:
        print(f"{name:<{w}}  {value:<{v}}  {target}")
    print("load average (1, 5, 15 min) at the start {:.2f} {:.2f} {:.2f}, at the end "
          "{:.2f} {:.2f} {:.2f}".format(*load0, *os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
