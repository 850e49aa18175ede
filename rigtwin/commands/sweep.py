"""``rigtwin sweep``: clunk maps, an experiment run over parameter grids or Latin-hypercube samples
on local processes or an existing Dask cluster, into a Parquet/CSV table and a PNG map."""

from __future__ import annotations

import os

# The solver works on 10-20 wide matrices: BLAS threads only add contention (set before numpy
# loads; worker processes inherit it).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from daq.outputs import add_force_argument, check_output
from rigtwin.commands._common import (
    nonneg_float,
    positive_float,
    positive_int,
    run_reporting_errors,
    seed_int,
)
from rigtwin.commands._progress import add_quiet_argument, progress_bar
from twin.errors import TwinError
from twin.experiments.definitions import RIG_TESTS
from twin.experiments.registry import DRIVING_EXPERIMENTS, EXPERIMENTS
from twin.sweep.apply import ALIASES, SCALES, kind_of
from twin.sweep.driver import run_sweep
from twin.sweep.metrics import CLUNK_MASS, DEFAULT_METRICS, METRICS
from twin.sweep.runner import SweepConfig, columns
from twin.sweep.spec import METHODS, SweepError, build_cases, parse_range
from twin.sweep.table import FORMATS, read_table, table_format
from twin.views.report.sweep_map import MASS_PARAMS, Mark, write_sweep_map

# The paper's rig experiments I and II (released mass per side), marked on mass maps.
_PAPER_MARKS = (("I", "mass-release-1"), ("II", "mass-release-2"))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rigtwin sweep",
        description=(
            "Clunk maps: run an experiment over a grid (or Latin-hypercube samples) of model and "
            "experiment parameters and tabulate, per case, the impacts above a closing-speed "
            "threshold, the peak closing speed, whether and when the clunk clearance separates, "
            "the peak twists, the peak pinion acceleration and the energy dissipated in the "
            "contacts; optionally the clunk threshold mass by bisection. Parameters: dotted "
            "parameter-file keys (clearance.parking_pawl_lash_m), named scales "
            f"({', '.join(SCALES)}, optionally .CLEARANCE) and experiment fields "
            f"(mass_left_kg, mean_load_torque_nm, ...; aliases: {', '.join(ALIASES)})."
        ),
        epilog=(
            "examples:\n"
            "  rigtwin sweep mass-release-2 --grid mass_kg=2:30:29 "
            "--grid lash_scale.parking_pawl=0.25:2:8 --out map.parquet --plot map.png\n"
            "  rigtwin sweep mass-release-2 --grid mass_kg=5:25 --grid damping_scale=0.5:2 "
            "--method lhs --samples 2000 --out lhs.csv\n"
            "  rigtwin sweep mass-release-2 --grid lash_scale=0.5:2:7 --metrics clunk_mass "
            "--out threshold.csv --plot threshold.png\n"
            "  rigtwin sweep mass-release-2 --grid mass_kg=5:25:21 --out map.parquet "
            "--dask tcp://10.0.0.5:8786\n"
            f"metrics: {', '.join((*METRICS, CLUNK_MASS))} (default: all but {CLUNK_MASS})\n"
            f"table formats (by suffix): {', '.join(FORMATS)}\n"
            "an interrupted sweep continues with --resume (cases already in the table are "
            "skipped)."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("experiment", choices=[*EXPERIMENTS, *DRIVING_EXPERIMENTS],
                    help="registered experiment")
    ap.add_argument("--grid", action="append", default=[], metavar="NAME=LO:HI:N",
                    help="a swept parameter: NAME=LO:HI:N (N values), NAME=V1,V2,... or, with "
                         "--method lhs, NAME=LO:HI (repeatable)")
    ap.add_argument("--method", choices=METHODS, default="grid",
                    help="full grid (default) or Latin-hypercube samples")
    ap.add_argument("--samples", type=positive_int, default=None, help="lhs: number of cases")
    ap.add_argument("--seed", type=seed_int, default=0, help="lhs: sampler seed (0)")
    ap.add_argument("--metrics", default=None, metavar="M1,M2",
                    help="metrics to tabulate (default: all but clunk_mass)")
    ap.add_argument("--threshold", type=nonneg_float, default=0.01, metavar="M/S",
                    help="closing speed from which an impact counts (default: 0.01 m/s)")
    ap.add_argument("--clunk-clearance", default=None, metavar="NAME",
                    help="clearance whose separation is the clunk (default: the model's first)")
    ap.add_argument("--model", default="rig", help="registered model (default: rig)")
    ap.add_argument("--params", type=Path, default=None, help="parameter file (default: shipped)")
    ap.add_argument("--dt", type=positive_float, default=5e-4, metavar="S",
                    help="output step in s of a fine-grid run (default: 0.0005)")
    ap.add_argument("--event-dt", type=nonneg_float, default=0.01, metavar="S",
                    help="find the events on this coarse grid and read the peaks in windows on "
                         "a 20 us grid (default: 0.01; 0: one run on the --dt grid)")
    ap.add_argument("--out", type=Path, required=True, help="table: .parquet or .csv")
    ap.add_argument("--plot", type=Path, default=None, metavar="MAP.png",
                    help="PNG map: heat map over the first two parameters, lines over one")
    ap.add_argument("--plot-metric", default=None, metavar="COLUMN",
                    help="table column drawn by --plot (default: impacts, else the first "
                         "metric column)")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--workers", type=positive_int, default=None,
                       help="local worker processes (default: the number of cores)")
    where.add_argument("--dask", default=None, metavar="ADDRESS",
                       help="run on an existing Dask cluster: tcp://host:port or a scheduler "
                            "file (optional extra 'dask')")
    ap.add_argument("--chunk-size", type=positive_int, default=None,
                    help="cases per task (default: about 8 tasks per worker, 4..256 cases)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the table at --out: skip the cases already in it")
    ap.add_argument("--json", action="store_true", help="print a JSON summary")
    add_force_argument(ap, "--out/--plot files")
    add_quiet_argument(ap)
    return ap


class OptionError(TwinError):
    """Options refused together before running (exit 2)."""


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("sweep", lambda: _run(args), usage=(OptionError, SweepError))


def _run(args: argparse.Namespace) -> int:
    table_format(args.out)
    if args.resume and args.force:
        raise OptionError("--resume and --force contradict each other")
    if not (args.resume and args.out.exists()):
        check_output(args.out, force=args.force, what="--out")
    if args.plot is not None:
        check_output(args.plot, force=args.force, what="--plot")
    metrics = DEFAULT_METRICS if args.metrics is None else tuple(
        m.strip() for m in args.metrics.split(",") if m.strip())
    ranges = [parse_range(g, bounds=args.method == "lhs") for g in args.grid]
    cases = build_cases(ranges, args.method, args.samples, args.seed)
    config = SweepConfig(args.experiment, args.model,
                         None if args.params is None else str(args.params), args.dt, metrics,
                         args.threshold, args.clunk_clearance,
                         coarse_dt_s=args.event_dt or None)
    metric_cols = columns(config)  # refuses unknown metrics before anything runs
    plot_metric = args.plot_metric or ("impacts" if "impacts" in metric_cols else metric_cols[0])
    if args.plot is not None and plot_metric not in metric_cols:
        raise OptionError(f"--plot-metric {plot_metric!r}: not a column of this sweep; "
                          f"choose from {', '.join(metric_cols)}")
    workers = args.workers or os.cpu_count() or 1
    with progress_bar("sweep", total=len(cases), unit="case", quiet=args.quiet) as update:
        summary = run_sweep(config, cases, args.out, workers=workers, dask=args.dask,
                            chunk_size=args.chunk_size, resume=args.resume, progress=update)
    if args.plot is not None:
        params = [r.name for r in ranges if len(r.values) > 1][:2] or [ranges[0].name]
        marks = _paper_marks(args.experiment, params)
        write_sweep_map(args.plot, read_table(args.out), params, plot_metric, marks,
                        f"{args.experiment}: {plot_metric} ({len(cases)} cases)")
    info = {"cases": summary.cases, "skipped": summary.skipped, "ran": summary.ran,
            "failed": summary.failed, "wall_s": summary.wall_s,
            "cases_per_s": summary.ran / summary.wall_s if summary.wall_s > 0 else None,
            "out": str(args.out), "plot": None if args.plot is None else str(args.plot)}
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        rate = "" if info["cases_per_s"] is None else f" ({info['cases_per_s']:.0f} cases/s)"
        print(f"sweep {args.experiment}: {summary.ran} cases run in {summary.wall_s:.2f} s"
              f"{rate}, {summary.skipped} already in the table, {summary.failed} failed")
        print(f"wrote {args.out}" + ("" if args.plot is None else f" and {args.plot}"))
    return 0


def _paper_marks(experiment: str, params: list[str]) -> list[Mark]:
    """Experiments I and II (their released mass) on a map whose x axis is the mass; on a 2-d
    map they sit at the other axis' base value (scale 1), when that is known."""
    if not params or params[0] not in MASS_PARAMS or experiment not in EXPERIMENTS:
        return []
    y: float | None = None
    if len(params) == 2:
        if kind_of(params[1]) != "scale":
            return []
        y = 1.0
    return [Mark(label, RIG_TESTS[name].mass_left_kg, y) for label, name in _PAPER_MARKS]


if __name__ == "__main__":
    sys.exit(main())
