"""``rigtwin replay``: run the twin against a recorded test and write the comparison.

The recording's masses and load arm set up the matching experiment; the model is simulated at
the measured timestamps from the release; the sensor map turns bridge millivolts into twist.
Outputs: a JSON summary (always), a Rerun recording with the dashboard blueprint (``--rrd``), a
PNG report (``--report``) and a copy of the MCAP with the simulated channels (``--write-sim``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from daq.errors import DaqError
from daq.outputs import add_force_argument, check_output, claimed_output
from twin.analysis.testrun import TWIST_CHANNELS, TestRun
from twin.errors import TwinError

EPILOG = """\
outputs (beside the recording unless a path is given):
  REC.summary.json   metrics, calibration and set-up (always)
  REC.rrd            --rrd: open with 'rerun REC.rrd'
  REC.report.png     --report: overlays, gaps, per-cycle frequency and damping
  REC.sim.mcap       --write-sim: the recording plus /twin/* channels (Foxglove plots them)
An existing output is refused (before the run) unless --force; an input never is written over.

examples:
  rigtwin replay recordings/mass-release-2.mcap --rrd --report
  rigtwin replay rec.mcap --calibration gauges.toml --write-sim out.mcap
  rigtwin replay rec.mcap --save-calibration gauges.toml   # keep the load-step gains
  rigtwin replay drops/*.mcap --report                       # a series of tests, one table
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin replay",
        description=(
            "Run the twin against a recorded mass-release or rocking test: simulate the "
            "recorded test at the measured timestamps, compare measured and simulated twist "
            "(NRMSE, first-mode frequency and damping per cycle, axle modes, lash crossings) "
            "and write a summary, a Rerun dashboard recording and a PNG report."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("recordings", type=Path, nargs="+", metavar="REC.mcap",
                   help="MCAP recording(s) made by 'rigtwin record' or 'rigtwin live'; with "
                        "several, each gets its outputs beside it and a table compares them")
    p.add_argument("--rrd", nargs="?", type=Path, const=True, default=None, metavar="OUT.rrd",
                   help="write the Rerun recording with the dashboard blueprint")
    p.add_argument("--report", nargs="?", type=Path, const=True, default=None,
                   metavar="OUT.png", help="write the PNG report")
    p.add_argument("--write-sim", nargs="?", type=Path, const=True, default=None,
                   metavar="OUT.mcap", help="write a copy of the MCAP with simulated channels")
    p.add_argument("--summary", type=Path, default=None, metavar="OUT.json",
                   help="where the JSON summary goes (default: REC.summary.json)")
    p.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                   help="gauge calibration file (TOML/JSON); default: gains from the load step")
    p.add_argument("--save-calibration", type=Path, default=None, metavar="FILE",
                   help="write the calibration used to FILE (reuse it with --calibration)")
    p.add_argument("--model", default="rig", help="registered model (default: %(default)s)")
    p.add_argument("--params", type=Path, default=None, metavar="FILE",
                   help="model parameter file (default: the shipped calibrated one)")
    p.add_argument("--solver", default="exact",
                   help="exact (default), radau, bdf or lsoda")
    p.add_argument("--allow-gaps", action="store_true",
                   help="run even when data is missing inside the analysis window (a chunk "
                        "'rigtwin recover' skipped, a time gap, dropped frames); the gaps are "
                        "marked in the summary, report and dashboard")
    p.add_argument("--json", action="store_true", help="print the summary JSON to stdout")
    add_force_argument(p, "outputs (summary, --rrd, --report, --write-sim, --save-calibration)")
    p.add_argument("-q", "--quiet", action="store_true", help="print only errors")
    return p


def _beside(rec: Path, value: Path | bool | None, suffix: str) -> Path | None:
    if value is None:
        return None
    if value is True:
        return rec.with_name(rec.stem + suffix)
    assert isinstance(value, Path)
    return value


def _outputs(args: argparse.Namespace, rec: Path) -> dict[str, Path]:
    """Every file this replay writes, by the option that names it."""
    outs = {"summary": args.summary or rec.with_name(rec.stem + ".summary.json")}
    for what, value, suffix in (("--rrd", args.rrd, ".rrd"),
                                ("--report", args.report, ".report.png"),
                                ("--write-sim", args.write_sim, ".sim.mcap")):
        path = _beside(rec, value, suffix)
        if path is not None:
            outs[what] = path
    if args.save_calibration:
        outs["--save-calibration"] = Path(args.save_calibration)
    return outs


def _jsonable(x: Any) -> Any:
    """NaN and inf become null; numpy scalars and arrays become plain Python."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def sim_channels(run: TestRun) -> list[Any]:
    """The /twin/* channels added by ``--write-sim``: twist measured (rad) and simulated, gaps."""
    from daq.mcapcopy import ExtraChannel

    post = np.flatnonzero(np.isfinite(run.simulated_rad[TWIST_CHANNELS[0]]))

    def rows(kind: str) -> Iterator[tuple[int, dict[str, Any]]]:
        for i in post:
            t = int(run.t_ns[i])
            d: dict[str, Any] = {"timestamp_ns": t}
            if kind == "gaps":
                d.update({f"{k}_m": float(v[i]) for k, v in run.gaps_m.items()})
            else:
                src = run.measured_rad if kind == "measured" else run.simulated_rad
                d.update({f"twist_{c}_rad": float(src[c][i]) for c in TWIST_CHANNELS})
                if kind == "residual":
                    d.update({f"twist_{c}_rad": float(run.residual_rad(c)[i])
                              for c in TWIST_CHANNELS})
            yield t, d

    def schema(kind: str, fields: list[str], unit: str) -> dict[str, Any]:
        props: dict[str, Any] = {"timestamp_ns": {"type": "integer",
                                                  "description": "measured sample time, ns"}}
        props.update({f: {"type": "number", "description": unit} for f in fields})
        return {"title": f"rigtwin.twin.{kind}", "type": "object", "properties": props,
                "required": ["timestamp_ns", *fields]}

    twist = [f"twist_{c}_rad" for c in TWIST_CHANNELS]
    gaps = [f"{k}_m" for k in run.gaps_m]
    return [
        ExtraChannel(f"/twin/{kind}", f"rigtwin.twin.{kind}", schema(kind, fields, unit),
                     rows(kind))
        for kind, fields, unit in (("measured", twist, "rad"), ("simulated", twist, "rad"),
                                   ("residual", twist, "rad"), ("gaps", gaps, "m"))
    ]


def _print_table(run: TestRun) -> None:
    cmp = run.comparison
    setup = run.setup
    print(f"test {run.test_id} ({run.experiment}) from {run.source}")
    masses = setup.get("masses_kg")
    if masses:
        print(f"  masses {masses[0]:.1f} / {masses[1]:.1f} kg, arm "
              f"{setup.get('arm_length_m', float('nan')):.2f} m, model {run.model}")
    fm = cmp.first_mode if cmp else None
    meas = fm.measured if fm else None
    sim = fm.simulated if fm else None
    print(f"  first mode: model {_f(fm and fm.model_hz, 3)} Hz; measured "
          f"{_f(meas and meas.mean_hz, 3)} Hz damped, {_f(meas and meas.natural_hz, 3)} Hz "
          f"natural; simulated {_f(sim and sim.mean_hz, 3)} Hz damped; damping measured "
          f"{_pct(meas and meas.mean_damping_ratio)}, simulated "
          f"{_pct(sim and sim.mean_damping_ratio)}")
    print(f"  {'channel':<14}{'gain mV/rad':>12}{'NRMSE 1.0 s':>13}{'NRMSE 1.4 s':>13}"
          f"{'axle mode meas/sim Hz':>24}")
    gains = run.calibration.get("channels", {})
    for ch in TWIST_CHANNELS:
        fit = cmp.channels.get(ch) if cmp else None
        nr = fit.nrmse if fit else {}
        ax = cmp.axle_mode.get(ch) if cmp else None
        g = (gains.get(ch) or {}).get("gain_mv_per_rad")
        axs = (f"{_f(ax.measured and ax.measured.hz)} / "
               f"{_f(ax.simulated and ax.simulated.hz)}") if ax else "n/a"
        print(f"  {ch:<14}{_f(g, 0):>12}{_f(nr.get('1.0'), 3):>13}{_f(nr.get('1.4'), 3):>13}"
              f"{axs:>24}")
    lash = cmp.lash if cmp else None
    for side in ("measured", "simulated"):
        d = getattr(lash, side) if lash else None
        counts = d.count if d else {}
        text = ", ".join(f"{k} {v}" for k, v in counts.items()) or "none"
        print(f"  lash crossings {side:<9}: {text}; first separation "
              f"{_f(d and d.first_separation_t_s, 3)} s")


def _f(x: Any, nd: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f"{float(x):.{nd}f}"


def _pct(x: Any) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f"{100 * float(x):.2f} %"


def replay_recording(args: argparse.Namespace) -> dict[str, Path]:
    """Run the twin against ``args.recording`` and write the outputs; returns what was written."""
    from twin.analysis.calibration import load_sensor_map
    from twin.analysis.measured import load_measured
    from twin.analysis.replay import run_against_twin
    from twin.errors import MeasurementError

    rec: Path = args.recording
    force = bool(getattr(args, "force", False))
    outs = _outputs(args, rec)
    inputs = [p for p in (rec, args.calibration, args.params) if p is not None]
    for what, path in outs.items():  # all of them before the (slow) run
        check_output(path, force=force, inputs=inputs, what=what)
    sensor_map = load_sensor_map(args.calibration) if args.calibration else None
    t0 = time.perf_counter()
    measured = load_measured(rec)
    if measured.gaps:
        t0 = measured.release_t_ns
        listed = "; ".join(g.format(t0) for g in measured.gaps[:3]) + \
            (f"; and {len(measured.gaps) - 3} more" if len(measured.gaps) > 3 else "")
        if not getattr(args, "allow_gaps", False):
            raise MeasurementError(
                f"{rec}: {len(measured.gaps)} gap(s) in the analysis window, the comparison "
                f"would be wrong there: {listed} (times from the release); "
                "--allow-gaps runs anyway and marks them")
        if not args.quiet:
            print(f"rigtwin replay: warning: {rec}: running across {len(measured.gaps)} "
                  f"gap(s): {listed}", file=sys.stderr)
    run = run_against_twin(measured, model=args.model, params_path=args.params,
                           sensor_map=sensor_map, solver=args.solver)
    written: dict[str, Path] = {}
    summary = _jsonable(run.summary())
    summary["gaps"] = [g.to_json() for g in measured.gaps]
    summary["replay_wall_s"] = time.perf_counter() - t0
    def claim(what: str) -> Any:
        return claimed_output(outs[what], force=force, inputs=inputs, what=what)

    with claim("summary") as out:
        out.write_text(json.dumps(summary, indent=2) + "\n")
    written["summary"] = out
    if args.save_calibration:
        from twin.analysis.calibration import SensorMap

        with claim("--save-calibration") as cal:
            SensorMap.from_dict(run.calibration).save(cal)
        written["calibration"] = cal
    if "--rrd" in outs:
        from twin.views.dashboard import write_rrd

        with claim("--rrd") as rrd:
            written["rrd"] = write_rrd(rrd, run)
    if "--report" in outs:
        from twin.views.report.sheet import write_report

        with claim("--report") as png:
            written["report"] = write_report(png, run)
    if "--write-sim" in outs:
        from daq.mcapcopy import copy_with_channels

        meta = {"rigtwin.twin": {
            "model": run.model,
            "calibration": json.dumps(_jsonable(run.calibration)),
            "setup": json.dumps(_jsonable(run.setup)),
            "release_t_ns": str(run.release_t_ns),
        }}
        with claim("--write-sim") as sim:
            written["sim"] = copy_with_channels(rec, sim, sim_channels(run), metadata=meta)
    if args.json:
        print(json.dumps(summary, indent=2))
    elif not args.quiet:
        _print_table(run)
    return written


def _series_row(summary: dict[str, Any]) -> str:
    from twin.analysis.comparison import Comparison

    cmp = Comparison.from_dict(summary.get("comparison") or {})
    fm = cmp.first_mode
    meas = fm.measured if fm else None
    left = cmp.channels.get("axle_left")
    nr = left.nrmse if left else {}
    passages = cmp.lash.measured if cmp.lash else None
    lash = passages.count if passages else {}
    masses = summary.get("setup", {}).get("masses_kg") or [math.nan, math.nan]
    return (f"{summary.get('test_id', '?')!s:>6} {summary.get('experiment', '?'):<16}"
            f"{_f(masses[0], 1):>8}{_f(masses[1], 1):>8}{_f(meas and meas.mean_hz, 3):>9}"
            f"{_f(meas and meas.natural_hz, 3):>9}{_f(fm and fm.model_hz, 3):>8}"
            f"{_f(nr.get('1.0'), 3):>8}{lash.get('parking_pawl', 0):>6}"
            f"{lash.get('final_drive', 0):>6}")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    recordings: list[Path] = args.recordings
    if len(recordings) > 1:
        explicit = [name for name in ("rrd", "report", "write_sim")
                    if isinstance(getattr(args, name), Path)]
        explicit += [name for name in ("summary", "save_calibration") if getattr(args, name)]
        if explicit:
            flags = ", ".join("--" + n.replace("_", "-") for n in explicit)
            print(f"rigtwin replay: error: {flags} with a path needs a single recording "
                  "(with several, outputs go beside each)", file=sys.stderr)
            return 2
    failed = 0
    rows: list[str] = []
    for rec in recordings:
        args.recording = rec
        try:
            written = replay_recording(args)
        except (DaqError, TwinError, OSError) as exc:
            print(f"rigtwin replay: error: {exc}", file=sys.stderr)
            failed += 1
            continue
        if not args.quiet and not args.json:
            for kind, path in written.items():
                print(f"  {kind:<12}{path}")
            if "rrd" in written:
                print(f"open the dashboard: rerun {written['rrd']}")
            if len(recordings) > 1:
                print()
        if len(recordings) > 1:
            rows.append(_series_row(json.loads(written["summary"].read_text())))
    if rows and not args.quiet and not args.json:
        print(f"{'test':>6} {'experiment':<16}{'m_L kg':>8}{'m_R kg':>8}{'f1 meas':>9}"
              f"{'f1 nat':>9}{'model':>8}{'NRMSE':>8}{'pawl':>6}{'FD':>6}")
        print("\n".join(rows))
        print("f1: first mode (Hz), damped and damping-corrected; NRMSE: left axle over 1.0 s; "
              "pawl/FD: measured lash passages")
    return 1 if failed else 0
