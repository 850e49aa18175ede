"""``rigtwin replay``: run the twin against a recorded test and write the comparison.

The recording's masses and load arm set up the matching experiment; the model is simulated at
the measured timestamps from the release; the sensor map turns bridge millivolts into twist.
Outputs: a JSON summary (always), a Rerun recording with the dashboard blueprint (``--rrd``), a
PNG report (``--report``) and a copy of the MCAP with the simulated channels (``--write-sim``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from daq.errors import DaqError
from daq.outputs import add_force_argument
from rigtwin.commands._common import (
    add_dbc_argument,
    add_rig_argument,
    float_in,
    mass_kg,
    run_reporting_errors,
)
from rigtwin.commands._progress import progress_bar
from twin.analysis.testrun import TWIST_CHANNELS, TestRun
from twin.errors import TwinError

if TYPE_CHECKING:
    from daq.schema import Event
    from twin.analysis.measured import TestWindow
    from twin.analysis.testsheet import TestFacts
    from twin.views.replay_files import ReplayRequest


class UsageError(TwinError):
    """Options that do not go together (exit 2)."""

EPILOG = """\
outputs (beside the recording, or in --out-dir, unless a path is given):
  REC.summary.json   metrics, calibration and set-up (always)
  REC.rrd            --rrd: open with 'rerun REC.rrd'
  REC.report.png     --report: overlays, gaps, per-cycle frequency and damping
  REC.sim.mcap       --write-sim: the recording plus /twin/* channels (Foxglove plots them)
An existing output is refused (before the run) unless --force; an input never is written over.
A recording holding several tests (several release events or magnet falling edges, or without
status several accelerometer knocks: a day of logging) replays each in its own window:
REC.001.summary.json, REC.002.summary.json, ... (index in time order; 'test_index' inside).

examples:
  rigtwin replay recordings/mass-release-2.mcap --rrd --report
  rigtwin replay rec.mcap --calibration gauges.toml --write-sim out.mcap
  rigtwin replay rec.mcap --save-calibration gauges.toml   # keep the load-step gains
  rigtwin replay drops/*.mcap --report                       # a series of tests, one table
  rigtwin replay day.mcap --out-dir results/                 # every test of a day's logging
  rigtwin replay /data/rec.mcap --rrd --out-dir .            # outputs in the current directory
  rigtwin replay test.blf --dbc amps.dbc --report            # a CAN log, decoded on the fly
  rigtwin replay drop.mcap --rig myrig.toml --mass-kg 20 --arm-m 0.6 --experiment mass-release-2
  rigtwin replay drops/*.mcap --rig myrig.toml --sheet tests.csv   # a rig without status

A rig without a status message: --mass-kg/--arm-m/--experiment/--test-id or a --sheet row
(file,test_id,mass_left_kg,mass_right_kg,arm_length_m,experiment) give what the rig does not
report (they win over the recording; the command line over the sheet); the release is found
from the bar accelerometers or the strain step. The output says where each figure came from.
"""


def build_parser() -> argparse.ArgumentParser:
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
    p.add_argument("recordings", type=Path, nargs="+", metavar="REC",
                   help="MCAP recording(s) made by 'rigtwin record' or 'rigtwin live', or CAN "
                        "logs (.blf .asc .log .csv .trc .db .mf4, decoded with --dbc); with "
                        "several, each gets its outputs beside it and a table compares them")
    add_dbc_argument(p)
    p.add_argument("--rrd", nargs="?", type=Path, const=True, default=None, metavar="OUT.rrd",
                   help="write the Rerun recording with the dashboard blueprint")
    p.add_argument("--report", nargs="?", type=Path, const=True, default=None,
                   metavar="OUT.png", help="write the PNG report")
    p.add_argument("--write-sim", nargs="?", type=Path, const=True, default=None,
                   metavar="OUT.mcap", help="write a copy of the MCAP with simulated channels")
    p.add_argument("-o", "--out-dir", type=Path, default=None, metavar="DIR",
                   help="write the default-named outputs (REC.summary.json, REC.rrd, ...) to DIR "
                        "(created if missing) instead of beside each recording")
    p.add_argument("--summary", type=Path, default=None, metavar="OUT.json",
                   help="where the JSON summary goes (default: REC.summary.json)")
    p.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                   help="gauge calibration file (TOML/JSON); default: gains from the load step")
    p.add_argument("--save-calibration", type=Path, default=None, metavar="FILE",
                   help="write the calibration used to FILE (reuse it with --calibration)")
    add_rig_argument(p)
    p.add_argument("--mass-kg", type=mass_kg, nargs="+", default=None, metavar="KG",
                   help="released mass per side (one value: both sides; two: left right)")
    p.add_argument("--arm-m", type=float_in(0.0, 10.0, lo_open=True, name="arm_m"),
                   default=None, metavar="M", help="load arm length")
    p.add_argument("--experiment", default=None, metavar="NAME",
                   help="registered experiment of the test (mass-release-1, mass-release-2, "
                        "rocking, ...)")
    p.add_argument("--test-id", default=None, metavar="ID", help="test id for the outputs")
    p.add_argument("--sheet", type=Path, default=None, metavar="FILE.csv",
                   help="test sheet with a row per recording (see below)")
    p.add_argument("--model", default="rig", help="registered model (default: %(default)s)")
    p.add_argument("--params", type=Path, default=None, metavar="FILE",
                   help="model parameter file (default: the shipped fitted one)")
    p.add_argument("--solver", default="exact",
                   help="exact (default), radau, bdf or lsoda")
    p.add_argument("--allow-gaps", action="store_true",
                   help="run even when data is missing inside the analysis window (a chunk "
                        "'rigtwin recover' skipped, a time gap, dropped frames); the gaps are "
                        "marked in the summary, report and dashboard")
    p.add_argument("--json", action="store_true", help="print the summary JSON to stdout")
    add_force_argument(p, "outputs (summary, --rrd, --report, --write-sim, --save-calibration)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="print only errors (and no progress bar over a series)")
    return p


def print_comparison(run: TestRun) -> None:
    """The measured-against-simulated table of one replay."""
    cmp = run.comparison
    setup = run.setup
    print(f"test {run.test_id} ({run.experiment}) from {run.source}")
    masses = setup.get("masses_kg")
    if masses:
        print(f"  masses {_f(masses[0], 1)} / {_f(masses[1], 1)} kg, arm "
              f"{_f(setup.get('arm_length_m'))} m, model {run.model}")
    for line in provenance_lines(setup.get("provenance") or {}, run.calibration,
                                 setup.get("release")):
        print("  " + line)
    fm = cmp.first_mode if cmp else None
    meas = fm.measured if fm else None
    sim = fm.simulated if fm else None
    print(f"  first mode: model {_f(fm and fm.model_hz, 3)} Hz; measured "
          f"{_f(meas and meas.mean_hz, 3)} Hz damped, {_f(meas and meas.natural_hz, 3)} Hz "
          f"natural; simulated {_f(sim and sim.mean_hz, 3)} Hz damped; damping measured "
          f"{_pct(meas and meas.mean_damping_ratio)}, simulated "
          f"{_pct(sim and sim.mean_damping_ratio)}")
    for side, cyc in (("measured", meas), ("simulated", sim)):
        for reason in (cyc.invalid_reasons if cyc else ()):
            print(f"  INVALID first mode ({side}): {reason}")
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
        flat = "; ".join(f"{k} " + ", ".join(f"{1e3 * x:.0f}" for x in v)
                         for k, v in (d.durations_s if d else {}).items() if v)
        if flat:
            print(f"    flat stretches (ms): {flat}")


#: provenance values that are the shipped rig's own way of knowing (nothing assumed)
_RECORDED = ("RIG_STATUS", "metadata")


def provenance_lines(prov: dict[str, str], calibration: dict[str, Any],
                     release: dict[str, Any] | None = None) -> list[str]:
    """Where the figures came from, when anything was given, assumed or not recorded (the
    shipped rig's recordings print nothing extra); always the release's method with its
    uncertainty and the calibration's source (flagged when model-dependent)."""
    out: list[str] = []
    figures = {k: v for k, v in prov.items() if k not in ("release", "rig", "timing")}
    given = {k: v for k, v in figures.items()
             if v not in _RECORDED and not v.startswith(("guessed", "not given"))}
    if given:
        out.append("given: " + "; ".join(f"{k} from {v}" for k, v in given.items()))
    missing = [f"{k} ({v.partition('(')[2].rstrip(')') or 'none'})"
               for k, v in figures.items() if v.startswith("not given")]
    if missing and not prov.get("rig", "").endswith("shipped.toml"):
        out.append("not recorded or given, assumed: " + ", ".join(missing))
    rel = prov.get("release", "")
    if rel:
        unc = (release or {}).get("uncertainty_ms")
        out.append(f"release: {rel}" + (f" (±{unc:.2f} ms)" if unc is not None else ""))
    if prov.get("timing"):
        out.append(f"timing: {prov['timing']}")
    info = calibration.get("info") or {}
    foreign = "rig" in prov and not prov["rig"].endswith("shipped.toml")
    if info.get("method") == "rig file" or foreign:
        out.append(f"rig file: {prov.get('rig', '?')}")
    dep = " (MODEL-DEPENDENT: gains divide by the twin's own static twist)" \
        if info.get("model_dependent") else ""
    out.append(f"calibration: {calibration.get('source', '?')}{dep}")
    return out


def _f(x: Any, nd: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f"{float(x):.{nd}f}"


def _pct(x: Any) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f"{100 * float(x):.2f} %"


def request_from_args(args: argparse.Namespace, rec: Path,
                      test: TestWindow | None = None, series: int = 1,
                      events: tuple[Event, ...] | None = None) -> ReplayRequest:
    """The typed replay of one recording (or one of its tests; ``series`` tests in all) that
    the options ask for; ``events``: the recording's, when read already."""
    from twin.views.replay_files import ReplayRequest

    return ReplayRequest(
        recording=rec, rrd=args.rrd, report=args.report, write_sim=args.write_sim,
        summary=args.summary, calibration=args.calibration,
        save_calibration=args.save_calibration, model=args.model, params=args.params,
        solver=args.solver, allow_gaps=args.allow_gaps, force=args.force, dbc=args.dbc,
        out_dir=args.out_dir, rig=args.rig, facts=facts_from_args(args), sheet=args.sheet,
        test=test, series=series, events=events,
    )


def facts_from_args(args: argparse.Namespace) -> TestFacts:
    """What --mass-kg/--arm-m/--experiment/--test-id say (None where not given)."""
    from twin.analysis.testsheet import TestFacts  # lazy: as the replay itself

    masses: list[float] = list(args.mass_kg or [])
    left = masses[0] if masses else None
    right = masses[-1] if masses else None
    return TestFacts(source="command line", test_id=args.test_id, mass_left_kg=left,
                     mass_right_kg=right, arm_length_m=args.arm_m, experiment=args.experiment)


def replay_and_print(request: ReplayRequest, *, json_out: bool = False,
                     quiet: bool = False) -> dict[str, Path]:
    """Replay one recording (:func:`twin.views.replay_files.replay_to_files`) and print its
    summary JSON (``json_out``) or comparison table (unless ``quiet``); what was written."""
    from twin.views.replay_files import replay_to_files

    def warn(text: str) -> None:
        print(f"rigtwin replay: warning: {text}", file=sys.stderr)

    result = replay_to_files(request, None if quiet else warn)
    if json_out:
        print(json.dumps(result.summary, indent=2))
    elif not quiet:
        print_comparison(result.run)
    return result.written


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


def _replay_one(args: argparse.Namespace, rec: Path, test: TestWindow | None,
                n_jobs: int, events: tuple[Event, ...] | None) -> dict[str, Path]:
    """Replay one recording of the command line (or one of its tests; ``n_jobs`` in all)
    and print what it wrote."""
    series = n_jobs > 1
    written = replay_and_print(request_from_args(args, rec, test, n_jobs, events),
                               json_out=args.json,
                               quiet=args.quiet)
    if not args.quiet and not args.json:
        for kind, path in written.items():
            print(f"  {kind:<12}{path}")
        if "rrd" in written:
            print(f"open the dashboard: rerun {written['rrd']}")
        if series:
            print()
    return written


def _tests(args: argparse.Namespace, rec: Path
           ) -> list[tuple[TestWindow | None, tuple[Event, ...] | None]]:
    """The tests of one recording: each marked release when it holds more than one
    (:func:`twin.analysis.measured.find_tests`), else the recording as one test (None, with
    the events find_tests read, so that they are not read twice)."""
    from twin.analysis.measured import find_tests  # lazy: as the replay itself
    from twin.analysis.rigfile import load_rig

    tests = find_tests(rec, rig=load_rig(args.rig) if args.rig else None, dbc=args.dbc)
    if len(tests) > 1:
        return [(t, None) for t in tests]
    return [(None, tests[0].events if tests else None)]


def _emit(text: str) -> None:
    if text:
        with tqdm.external_write_mode():
            sys.stdout.write(text)
            sys.stdout.flush()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("replay", lambda: _run(args), also=(OSError,),
                                usage=(UsageError,))


def _explicit_paths(args: argparse.Namespace) -> bool:
    """Output paths given that a series cannot use (said on stderr), or False."""
    explicit = [name for name in ("rrd", "report", "write_sim")
                if isinstance(getattr(args, name), Path)]
    explicit += [name for name in ("summary", "save_calibration") if getattr(args, name)]
    if explicit:
        flags = ", ".join("--" + n.replace("_", "-") for n in explicit)
        print(f"rigtwin replay: error: {flags} with a path needs a single recording of a single "
              "test (with several, outputs go beside each recording or into --out-dir)",
              file=sys.stderr)
    return bool(explicit)


def _run(args: argparse.Namespace) -> int:
    recordings: list[Path] = args.recordings
    if args.mass_kg is not None and len(args.mass_kg) > 2:
        raise UsageError("--mass-kg takes one value (both sides) or two (left right)")
    if len(recordings) > 1 and _explicit_paths(args):
        return 2
    failed = 0
    jobs: list[tuple[Path, TestWindow | None, tuple[Event, ...] | None]] = []
    for rec in recordings:  # a recording with several releases is several tests
        try:
            jobs += [(rec, t, ev) for t, ev in _tests(args, rec)]
        except (DaqError, TwinError, OSError) as exc:
            print(f"rigtwin replay: error: {exc}", file=sys.stderr)
            failed += 1
    if len(jobs) > 1 and _explicit_paths(args):
        return 2
    many = sorted({rec for rec, t, _ev in jobs if t is not None})
    if args.write_sim is not None and many:
        print(f"rigtwin replay: error: --write-sim copies the whole recording, and {many[0]} "
              "holds several tests (one copy each would repeat it)", file=sys.stderr)
        return 2
    if args.out_dir is not None:
        try:
            args.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DaqError(f"{args.out_dir}: cannot create the --out-dir directory: "
                           f"{exc.strerror}") from exc
    logs = [r for r in recordings if r.suffix.lower() != ".mcap"]
    if args.write_sim is not None and logs:
        print(f"rigtwin replay: error: --write-sim copies an MCAP recording, {logs[0]} is not "
              f"one; 'rigtwin import {logs[0]}' makes it one", file=sys.stderr)
        return 2
    rows: list[str] = []
    series = len(jobs) > 1
    # a bar over a series only; one replay's text goes out above it, whole (tqdm clears and
    # redraws the bar around it)
    with progress_bar("replay", total=len(jobs), unit="test",
                      quiet=args.quiet or not series) as advance:
        for rec, test, events in jobs:
            text = io.StringIO()
            try:
                with contextlib.redirect_stdout(text):
                    written = _replay_one(args, rec, test, len(jobs), events)
            except (DaqError, TwinError, OSError) as exc:  # the next test still runs
                _emit(text.getvalue())
                where = f" (test {test.index} of {rec})" if test is not None else ""
                print(f"rigtwin replay: error: {exc}{where}", file=sys.stderr)
                failed += 1
                advance(1)
                continue
            _emit(text.getvalue())
            if series:
                rows.append(_series_row(json.loads(written["summary"].read_text())))
            advance(1)
    if rows and not args.quiet and not args.json:
        print(f"{'test':>6} {'experiment':<16}{'m_L kg':>8}{'m_R kg':>8}{'f1 meas':>9}"
              f"{'f1 nat':>9}{'model':>8}{'NRMSE':>8}{'pawl':>6}{'FD':>6}")
        print("\n".join(rows))
        print("f1: first mode (Hz), damped and damping-corrected; NRMSE: left axle over 1.0 s; "
              "pawl/FD: measured lash passages")
    return 1 if failed else 0
