"""``rigtwin identify``: fit rig parameters to recorded tests and write a parameter file."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from daq.outputs import add_force_argument, check_output
from rigtwin.commands._common import add_rig_argument, run_reporting_errors
from rigtwin.commands._progress import add_quiet_argument, progress_bar
from twin.analysis.measured import load_measured
from twin.analysis.rigfile import load_rig
from twin.errors import TwinError
from twin.identify.fit import IdentifyResult, identified_header, identify
from twin.identify.params import GROUPS, STATE_GROUP, IdentifyError, expand, write_params
from twin.model.paramfile import DEFAULT_RIG_PARAMS
from twin.powertrain.models import get_model

EPILOG = f"""\
free parameter groups: {', '.join(f'{g} ({", ".join(n)})' for g, n in GROUPS.items())};
or any dotted parameter-file key (e.g. stiffness.output_shaft_nm_per_rad).
Which test informs what: friction, damping and stiffness from experiment I (mass-release-1);
lashes need a test that reaches the far flank (refused otherwise, also when experiment II's
clunk is single-sided): a rocking test (its free response after the hands-off, fitted
with the twin's state there, reported as state.*; the lash and stiffening groups); the
splines of [[extra_clearance]] tables are lashes too (a rocking test fixes the pawl and
final-drive sum far better than the split: the sum at the ring gear is reported; hold one
with --set if the split matters); the mean load and the gauge offsets from the static
levels; gains together with the stiffnesses (correlation reported), and only as accurate as
the start file's inertias (hub, torsion bar, flywheel): one scale on all inertias,
stiffnesses and damping reads the same. Experiment I does not excite the output shaft's own
mode: its gain comes out with its stiffness held (--set).

examples:
  rigtwin identify drop1.mcap --free friction,damping,stiffness --out rig-identified.toml
  rigtwin identify drop1.mcap --hold-out drop2.mcap --report fit.png --out rig-id.toml
  rigtwin identify drop1.mcap --free friction,damping,stiffness,gains \\
      --set stiffness.output_shaft_nm_per_rad=41900 --out rig-id.toml   # a known shaft
  rigtwin replay drop2.mcap --params rig-id.toml          # the identified twin against a test
"""


def _window(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected START:END in s, e.g. 0:4") from None
    if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= START < END")
    return a, b


def _weight(text: str) -> float:
    try:
        w = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number >= 0") from None
    if not (math.isfinite(w) and w >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: need a finite weight >= 0")
    return w


def _held(text: str) -> tuple[str, float]:
    key, sep, value = text.partition("=")
    try:
        v = float(value)
    except ValueError:
        v = math.nan
    if not sep or not key.strip() or not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE with a number, e.g. "
                                         "stiffness.output_shaft_nm_per_rad=41900")
    return key.strip(), v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin identify", description="Fit rig parameters to recorded tests (scipy "
        "least_squares on the twist channels, exact solver) and write a parameter file that "
        "replay --params and live --params take.", epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recordings", type=Path, nargs="+", metavar="REC",
                   help="recordings to fit (mass-release tests; rocking tests for the lashes)")
    add_rig_argument(p)
    p.add_argument("--params", type=Path, default=None, metavar="START.toml",
                   help="start parameter file (default: the shipped rig.toml)")
    p.add_argument("--free", default="friction,damping",
                   help="comma-separated groups or keys to fit (default: %(default)s)")
    p.add_argument("--set", type=_held, action="append", default=[], metavar="KEY=VALUE",
                   dest="held", help="hold a value known from elsewhere (CAD, a torsion test, "
                   "a lash check) through the fit: a parameter-file key, or gain.<channel> "
                   "(mV/rad) as a known gauge calibration; repeatable")
    p.add_argument("--window", type=_window, default=(0.0, 4.0), metavar="START:END",
                   help="fit window in s after the release (default: 0:4)")
    p.add_argument("--hold-out", type=Path, nargs="+", default=[], metavar="REC",
                   help="recordings not fitted, only predicted (NRMSE over 0-2 s and more)")
    p.add_argument("--accel-weight", type=_weight, default=0.0, metavar="W",
                   help="weight of each bar accelerometer (absolute m/s^2, low-passed) in the "
                   "cost against a bridge channel's; 0: not used (default)")
    p.add_argument("--out", type=Path, required=True, metavar="OUT.toml",
                   help="identified parameter file")
    p.add_argument("--report", type=Path, default=None, metavar="FIT.png",
                   help="plot measured vs twin before/after per test and channel")
    p.add_argument("--json", action="store_true", help="print the result as JSON to stdout")
    add_force_argument(p, "outputs (--out, --report)")
    add_quiet_argument(p)
    return p


def print_result(res: IdentifyResult) -> None:
    print(f"identified from {', '.join(res.recordings)}: {res.n_solves} solves, "
          f"{res.solve_wall_s:.1f} s solving ({1e3 * res.solve_wall_s / max(res.n_solves, 1):.0f}"
          f" ms each), {res.wall_s:.1f} s in all; cost {res.cost_before:.4g} -> "
          f"{res.cost_after:.4g}")
    if res.setup_solves:
        print(f"  (and {res.setup_solves} short runs fitting the rocking tests' states at the "
              "hands-off)")
    for v in res.values:
        if v.group == STATE_GROUP:  # modal amplitudes of a rocking start: counted, not listed
            continue
        print(f"  {v.name:42s} {v.value:12.6g} +- {v.se:.2g}  (start {v.start:.6g})")
    for v in res.combined:  # what the data fix better than its parts
        print(f"  {v.name:42s} {v.value:12.6g} +- {v.se:.2g}  (start {v.start:.6g}; a sum, "
              "not a file key)")
    n_state = sum(v.group == STATE_GROUP for v in res.values)
    if n_state:
        print(f"  (and {n_state} state.* values: the rocking tests' states at the hands-off, in "
              "--json)")
    for w in res.warnings:
        print(f"  warning: {w}")
    print("NRMSE before -> after (twist, measured peak-to-peak):")
    for rec in dict.fromkeys(c.recording for c in res.nrmse):
        rows = [c for c in res.nrmse if c.recording == rec]
        tag = " (held out)" if rows[0].held_out else ""
        print(f"  {rec}{tag}")
        for win in dict.fromkeys(c.window_s for c in rows):
            cells = "  ".join(f"{c.channel} {c.before:.3f}->{c.after:.3f}"
                              for c in rows if c.window_s == win)
            print(f"    {win[0]:g}-{win[1]:g} s: {cells}")
    for c in res.cycles:
        md = ", ".join(f"{z:.3f}" for z in c.measured_damping) or "-"
        sd = ", ".join(f"{z:.3f}" for z in c.simulated_damping) or "-"
        print(f"  {c.recording}: first mode {c.measured_hz:.3f} Hz measured, "
              f"{c.simulated_hz:.3f} Hz twin; damping per cycle measured [{md}], twin [{sd}]")


def _run(args: argparse.Namespace) -> int:
    inputs = [*args.recordings, *args.hold_out]
    check_output(args.out, force=args.force, inputs=inputs, what="--out")
    if args.report is not None:
        check_output(args.report, force=args.force, inputs=inputs, what="--report")
    free = [f.strip() for f in args.free.split(",") if f.strip()]
    expand(free)  # unknown names fail before any loading
    rig = load_rig(args.rig) if args.rig else None
    start = args.params or DEFAULT_RIG_PARAMS
    recs = [load_measured(r, rig=rig) for r in args.recordings]
    held = [load_measured(r, rig=rig) for r in args.hold_out]
    with progress_bar("identify", unit="solve", quiet=args.quiet) as update:
        res = identify(recs, Path(start), free, window_s=args.window, hold_out=held,
                       gauges=dict(rig.gauges) if rig is not None else None, progress=update,
                       accel_weight=args.accel_weight, held=dict(args.held))
    write_params(args.out, res.document, identified_header(res, str(start)))
    try:  # the normal validating loader: what replay/live --params will do
        get_model("rig", args.out)
    except TwinError as exc:
        raise IdentifyError(f"{args.out}: the identified file does not load: {exc}") from exc
    if args.report is not None:
        from twin.views.report.identify import write_identify_report  # lazy: matplotlib

        write_identify_report(res, args.report)
    if args.json:
        json.dump(res.to_dict(), sys.stdout, indent=2)
        print()
    else:
        print_result(res)
        print(f"wrote {args.out}" + (f" and {args.report}" if args.report else ""))
    return 0



def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("identify", lambda: _run(args))
