"""``rigtwin simulate``: run a registered experiment on a model with a registered solver."""

from __future__ import annotations

import os

# The solver works on 10-20 wide matrices: BLAS threads only add contention, so one thread
# unless the user asks otherwise (must be set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import csv
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from daq.outputs import add_force_argument, check_output, claimed_output
from rigtwin.commands._common import (
    float_in,
    mass_kg,
    nonneg_float,
    positive_float,
    positive_int,
    run_reporting_errors,
)
from rigtwin.commands._progress import add_quiet_argument, progress_bar
from twin.errors import TwinError
from twin.experiments.clunk import VARIANTS
from twin.experiments.registry import (
    DRIVING_EXPERIMENTS,
    EXPERIMENTS,
    build_experiment,
    run_driving_experiment,
)
from twin.solvers.integrate import SOLVERS, SimulationResult, n_output_samples, output_bytes, solve

if TYPE_CHECKING:
    from twin.experiments.clunk import ClunkResult
    from twin.model.system import System

# Derived channels reported as peak twists, by their short JSON name.
_TWISTS = {
    "axle_left": "twist_axle_left",
    "axle_right": "twist_axle_right",
    "output_shaft": "twist_output_shaft",
}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rigtwin simulate",
        description=(
            "Simulate one of the rig's free-vibration experiments (masses hung on the torsion "
            "bars, released at t = 0; or the driveline rocked by hand) and report the tooth "
            "impacts at the parking pawl and the final drive and the peak axle and output-shaft "
            "twists. The default solver is exact: the model is linear between contact changes, "
            "so each stretch is solved in closed form and every lash crossing is located by "
            "root finding. radau, bdf and lsoda are scipy reference solvers. "
            "at-clunk is the paper's driving event on the automatic-transmission powertrain "
            "(at-powertrain): throttle lift at 4 s, brake tap released at 4.5 s and held from "
            "5 s, over a hill; 8 s with the exact solver and inputs held per 0.2 ms step."
        ),
        epilog=(
            "examples:\n"
            "  rigtwin simulate mass-release-2\n"
            "  rigtwin simulate mass-release-2 --solver radau --duration 1 --json\n"
            "  rigtwin simulate mass-release-1 --mass-left 6 --mass-right 4 --out run.npz\n"
            "  rigtwin simulate rocking --hand-torque 100 --rock-cycles 4 --out run.csv\n"
            "  rigtwin simulate at-clunk --variant low-damping --report clunk.png\n"
            f"experiments: {', '.join([*EXPERIMENTS, *DRIVING_EXPERIMENTS])}\n"
            f"at-clunk variants: {', '.join(VARIANTS)}\n"
            f"output formats (by suffix): {', '.join(EXPORTERS)}\n"
            "impact side +1 is the flank loaded by the hanging masses (rig) or the drive flank "
            "(at-clunk), -1 the other one."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("experiment", choices=[*EXPERIMENTS, *DRIVING_EXPERIMENTS],
                    help="registered experiment")
    ap.add_argument("--model", default=None,
                    help="registered model name (default: rig; at-powertrain for at-clunk)")
    ap.add_argument("--params", type=Path, default=None, help="parameter file (default: shipped)")
    ap.add_argument("--solver", choices=list(SOLVERS), default="exact", help="default: exact")
    ap.add_argument("--duration", type=positive_float, default=None, metavar="S",
                    help="simulated time in s (default: the experiment's own, 3 s or 6 s)")
    ap.add_argument("--dt", type=positive_float, default=None, metavar="S",
                    help="output step in s (default: 0.0005; at-clunk: its 0.2 ms hold step)")
    ap.add_argument("--max-step", type=positive_float, default=1e-4, metavar="S",
                    help="max step of the scipy solvers in s (default: 1e-4, as in the paper)")
    ap.add_argument("--rtol", type=float_in(0.0, 1.0, lo_open=True, hi_open=True), default=1e-6,
                    help="scipy solvers' rtol (1e-6)")
    ap.add_argument("--atol", type=positive_float, default=1e-12,
                    help="scipy solvers' atol (1e-12)")
    ap.add_argument("--mass-left", type=mass_kg, default=None, metavar="KG",
                    help="released mass on the left bar")
    ap.add_argument("--mass-right", type=mass_kg, default=None, metavar="KG",
                    help="released mass on the right bar")
    ap.add_argument("--arm", type=float_in(0.0, 10.0), default=None, metavar="M",
                    help="load arm length (default: from the model)")
    ap.add_argument("--mean-load", type=nonneg_float, default=None, metavar="NM",
                    help="mean load T_M per side (default: from the model)")
    ap.add_argument("--hand-torque", type=positive_float, default=None, metavar="NM",
                    help="rocking: hand torque amplitude per hub")
    ap.add_argument("--rock-cycles", type=positive_int, default=None,
                    help="rocking: number of cycles")
    ap.add_argument("--rock-frequency", type=float_in(0.01, 5e4), default=None, metavar="HZ",
                    help="rocking: frequency (default: first mode)")
    ap.add_argument("--variant", choices=list(VARIANTS), default=None,
                    help="at-clunk: study of paper 5.7 (default: baseline)")
    ap.add_argument("--report", type=Path, default=None, metavar="OUT.png",
                    help="at-clunk: write a PNG like the paper's figures 9-15")
    ap.add_argument("--out", type=Path, default=None,
                    help="write the sampled result (.npz or .csv)")
    ap.add_argument("--max-memory-gb", type=positive_float, default=DEFAULT_MAX_MEMORY_GB,
                    metavar="GB", help="refuse a run whose sampled output would need more "
                    "memory than this (default: %(default)s)")
    ap.add_argument("--json", action="store_true", help="print a JSON summary")
    add_force_argument(ap, "--out/--report files")
    add_quiet_argument(ap)
    return ap


DEFAULT_MAX_MEMORY_GB = 4.0
# Peak memory per byte of result by output format (measured with --dt 1e-5: the run alone grows
# by 1x the result, writing .npz by 1.7x, .csv by 4x through its Python lists).
_MEMORY_FACTOR = {None: 1.0, ".npz": 2.0, ".csv": 4.0}
_CLUNK_STEP_S = 2e-4  # at-clunk's fixed hold step (twin.experiments.clunk.run's default)


def check_memory(system: System, duration_s: float, dt_s: float, out: Path | None,
                 max_memory_gb: float) -> None:
    """Refuse (OptionError) a run whose output would need more than ``max_memory_gb``."""
    n = n_output_samples(duration_s, dt_s)
    suffix = None if out is None else out.suffix.lower()
    need_gb = output_bytes(system, n) * _MEMORY_FACTOR.get(suffix, 4.0) / 1e9
    if need_gb > max_memory_gb:
        raise OptionError(
            f"{duration_s:g} s at an output step of {dt_s:g} s is {n} samples, about "
            f"{need_gb:.3g} GB in memory, above --max-memory-gb {max_memory_gb:g}; raise --dt, "
            "shorten --duration or raise --max-memory-gb"
        )


class OptionError(TwinError):
    """The options together ask for something refused before running (exit 2)."""


def _check_outputs(args: argparse.Namespace) -> None:
    """--out and --report can be created, before any simulating (raises OutputError)."""
    inputs = [args.params] if args.params is not None else []
    for path, what in ((args.out, "--out"), (args.report, "--report")):
        if path is not None:
            check_output(path, force=args.force, inputs=inputs, what=what)


def _export(path: Path, force: bool, write: Any) -> None:
    """Claim ``path`` (O_EXCL) and let ``write(path)`` fill it; removed again on failure."""
    try:
        with claimed_output(path, force=force, what="--out") as out:
            write(out)
    except OSError as exc:
        raise TwinError(f"{path}: cannot write: {exc.strerror or exc}") from exc


def summary(experiment: str, duration_s: float, result: SimulationResult) -> dict[str, Any]:
    """The machine-readable summary printed by ``--json``."""
    return {
        "experiment": experiment,
        "solver": result.solver,
        "duration_s": duration_s,
        "solve_wall_s": result.solve_wall_s,
        "impacts": [
            {"t_s": float(i.t_s), "element": i.element, "side": int(i.side),
             "rel_velocity_m_per_s": float(i.rel_velocity_m_per_s)}
            for i in result.impacts
        ],
        "peak_twist_rad": {
            short: float(np.abs(result.channels[name]).max()) if name in result.channels
            else None
            for short, name in _TWISTS.items()
        },
    }


def _columns(result: SimulationResult) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {"t_s": result.t_s}
    for name, values in result.channels.items():
        cols[f"{name}_rad"] = values
    for k, name in enumerate(result.clearance_names):
        cols[f"gap_{name}_m"] = result.gaps_m[k]
    return cols


def _write_npz(path: Path, result: SimulationResult) -> None:
    imp = result.impacts
    arrays: dict[str, np.ndarray] = {
        "theta_rad": result.theta_rad,
        "omega_rad_per_s": result.omega_rad_per_s,
        "dof_names": np.array(result.dof_names),
        "clearance_names": np.array(result.clearance_names),
        "state_t_s": result.state_t_s,
        "states": result.states,
        "impact_t_s": np.array([i.t_s for i in imp], dtype=float),
        "impact_element": np.array([i.element for i in imp], dtype=str),
        "impact_side": np.array([i.side for i in imp], dtype=np.int64),
        "impact_rel_velocity_m_per_s": np.array(
            [i.rel_velocity_m_per_s for i in imp], dtype=float
        ),
        "solver": np.array(result.solver),
        **_columns(result),
    }
    with path.open("wb") as fh:
        np.savez_compressed(fh, allow_pickle=False, **arrays)


def _write_csv(path: Path, result: SimulationResult) -> None:
    cols = _columns(result)
    for k, name in enumerate(result.dof_names):
        cols[f"theta_{name}_rad"] = result.theta_rad[k]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows(zip(*(c.tolist() for c in cols.values()), strict=True))


# Explicit registry of export formats by file suffix.
EXPORTERS: dict[str, Callable[[Path, SimulationResult], None]] = {
    ".npz": _write_npz,
    ".csv": _write_csv,
}


def _text(info: dict[str, Any], setup_params: dict[str, float]) -> str:
    lines = [
        f"experiment {info['experiment']}  solver {info['solver']}  "
        f"{info['duration_s']:g} s simulated in {info['solve_wall_s'] * 1e3:.1f} ms",
        "parameters: " + ", ".join(f"{k}={v:g}" for k, v in setup_params.items()),
        "peak twist: " + ", ".join(
            f"{k} {v * 1e3:.3f} mrad" for k, v in info["peak_twist_rad"].items() if v is not None
        ),
    ]
    imps = info["impacts"]
    if not imps:
        lines.append("impacts: none (the lashes stay closed)")
    else:
        by: dict[tuple[str, int], list[float]] = {}
        for i in imps:
            by.setdefault((i["element"], i["side"]), []).append(i["t_s"])
        lines.append(f"impacts: {len(imps)}")
        for (el, side), ts in sorted(by.items()):
            lines.append(f"  {el:<13} side {side:+d}: {len(ts):4d}  first {ts[0]:.4f} s  "
                         f"last {ts[-1]:.4f} s")
    return "\n".join(lines)


_RIG_ONLY = ("mass_left", "mass_right", "arm", "mean_load", "hand_torque", "rock_cycles",
             "rock_frequency", "dt")


def _first(times: list[float]) -> float | None:
    return times[0] if times else None


def driving_summary(name: str, r: ClunkResult) -> dict[str, Any]:
    """The ``--json`` summary of a driving event."""
    sim = r.sim
    meshes = sim.clearance_names
    return {
        "experiment": name,
        "variant": r.setup.variant.name,
        "model": r.setup.system.name,
        "solver": "exact (inputs held per step)",
        "step_s": r.step_s,
        "duration_s": float(sim.t_s[-1]),
        "wall_s": r.wall_s,
        "solve_wall_s": sim.solve_wall_s,
        "relaxation_passes": r.passes,
        "turbine_drag_nms_per_rad": r.setup.system.require_vehicle().turbine_drag_nms_per_rad,
        "first_separation_t_s": {m: _first(r.separations_in(m, 0.0, np.inf)) for m in meshes},
        "impact_bursts": {
            m: [{"t_first_s": a, "t_last_s": b, "impacts": n} for a, b, n in r.bursts(m)]
            for m in meshes
        },
        "impacts": [
            {"t_s": float(i.t_s), "element": i.element, "side": int(i.side),
             "rel_velocity_m_per_s": float(i.rel_velocity_m_per_s)}
            for i in sim.impacts
        ],
        "peak_twist_rad": {
            name.removeprefix("twist_"): float(np.abs(v).max()) for name, v in sim.channels.items()
        },
    }


def _driving_text(info: dict[str, Any]) -> str:
    lines = [
        f"experiment {info['experiment']}  variant {info['variant']}  model {info['model']}  "
        f"{info['duration_s']:g} s simulated in {info['wall_s']:.2f} s "
        f"({info['relaxation_passes']} exact runs, inputs held per {info['step_s'] * 1e3:g} ms)",
        f"turbine drag d1 {info['turbine_drag_nms_per_rad']:.3g} N m s/rad",
        "peak twist: " + ", ".join(
            f"{k} {v * 1e3:.2f} mrad" for k, v in info["peak_twist_rad"].items()),
    ]
    for mesh, bursts in info["impact_bursts"].items():
        sep = info["first_separation_t_s"][mesh]
        n = sum(b["impacts"] for b in bursts)
        head = f"  {mesh:<10} first separation " + ("none" if sep is None else f"{sep:.4f} s")
        lines.append(f"{head}, {n} impacts in {len(bursts)} bursts")
        for b in bursts[:12]:
            lines.append(f"      {b['t_first_s']:.4f}-{b['t_last_s']:.4f} s  {b['impacts']:3d}")
        if len(bursts) > 12:
            lines.append(f"      ... {len(bursts) - 12} more bursts")
    return "\n".join(lines)


def _run_driving(args: argparse.Namespace) -> int:
    from twin.views.report.clunk import write_clunk_report

    given = [f"--{k.replace('_', '-')}" for k in _RIG_ONLY if getattr(args, k) is not None]
    if given:
        raise TwinError(f"{args.experiment}: option(s) {', '.join(given)} are for the rig "
                        "experiments only")
    if args.model not in (None, "at-powertrain"):
        raise TwinError(f"{args.experiment}: runs on model at-powertrain, not {args.model!r}")
    if args.solver != "exact":
        raise TwinError(f"{args.experiment}: runs the exact solver with held inputs; the "
                        "continuous-input Radau reference is "
                        "twin.experiments.clunk.reference_run")
    if args.out is not None and args.out.suffix.lower() not in EXPORTERS:
        raise TwinError(f"{args.out}: unknown output format {args.out.suffix!r}; "
                        f"use one of {', '.join(EXPORTERS)}")
    _check_outputs(args)
    opts: dict[str, Any] = {}
    if args.duration is not None:
        from twin.powertrain.models import get_model

        opts["duration_s"] = args.duration
        check_memory(get_model("at-powertrain", params_path=args.params), args.duration,
                     _CLUNK_STEP_S, args.out, args.max_memory_gb)
    from twin.powertrain.driving import DrivingEvent

    duration_s = DrivingEvent().duration_s if args.duration is None else args.duration
    # a bar over the simulated time, in hold steps (~7 s of work for the default 8 s event)
    with progress_bar(args.experiment, total=round(duration_s / _CLUNK_STEP_S), unit="step",
                      unit_scale=True, quiet=args.quiet) as update:
        result = run_driving_experiment(args.experiment, args.variant or "baseline",
                                        args.params, progress=update, **opts)
    info = driving_summary(args.experiment, result)
    if args.out is not None:
        _export(args.out, args.force,
                lambda p: EXPORTERS[args.out.suffix.lower()](p, result.sim))
    if args.report is not None:
        with claimed_output(args.report, force=args.force, what="--report") as png:
            write_clunk_report(png, result)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(_driving_text(info))
        for path in (args.out, args.report):
            if path is not None:
                print(f"wrote {path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("simulate", lambda: _run(args), usage=(OptionError,))


def _run(args: argparse.Namespace) -> int:
    if args.experiment in DRIVING_EXPERIMENTS:
        return _run_driving(args)
    from twin.powertrain.models import get_model

    if args.variant is not None or args.report is not None:
        raise TwinError(f"{args.experiment}: --variant and --report are for at-clunk only")
    if args.dt is None:
        args.dt = 5e-4
    if args.model is None:
        args.model = "rig"

    if args.out is not None and args.out.suffix.lower() not in EXPORTERS:
        raise TwinError(
            f"{args.out}: unknown output format {args.out.suffix!r}; "
            f"use one of {', '.join(EXPORTERS)}"
        )
    _check_outputs(args)
    system = get_model(args.model, params_path=args.params)
    overrides = {
        "mass_left_kg": args.mass_left, "mass_right_kg": args.mass_right,
        "arm_length_m": args.arm, "mean_load_torque_nm": args.mean_load,
        "duration_s": args.duration, "hand_torque_nm": args.hand_torque,
        "rock_cycles": args.rock_cycles, "rock_frequency_hz": args.rock_frequency,
    }
    setup = build_experiment(args.experiment, system, **overrides)
    check_memory(system, setup.duration_s, args.dt, args.out, args.max_memory_gb)
    result = solve(system, setup, solver=args.solver, dt_s=args.dt,
                   max_step_s=args.max_step, rtol=args.rtol, atol=args.atol)
    info = summary(args.experiment, setup.duration_s, result)
    if args.out is not None:
        _export(args.out, args.force, lambda p: EXPORTERS[args.out.suffix.lower()](p, result))
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(_text(info, setup.parameters))
        if args.out is not None:
            print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
