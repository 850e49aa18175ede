"""``rigtwin export``: a recording's raw frames through python-can's log writers, or its decoded
signals as a CSV/Parquet table."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from daq.extras import require_extra
from daq.outputs import add_force_argument
from rigtwin.commands._common import (
    add_dbc_argument,
    add_filter_argument,
    add_rig_argument,
    rig_dbc,
    run_reporting_errors,
)
from rigtwin.commands._progress import add_quiet_argument, progress_bar

EXAMPLES = """
examples:
  rigtwin export test.mcap -o test.blf                 format from the suffix
  rigtwin export test.mcap -o strain.parquet --message STRAIN
  rigtwin export test.mcap -o signals.csv --signals    decoded signals (.csv alone: frames)
  rigtwin export rig.asc -o rig.trc --filter 110:7FF   any CAN log in, too
  rigtwin export test.mcap -f asc --beside             test.asc beside the input
"""


def build_parser() -> argparse.ArgumentParser:
    from daq.export import EXPORT_FORMATS

    formats = "\n".join(f"  {f.name:<12} {f.suffix:<9} {f.description}"
                        for f in EXPORT_FORMATS.values())
    p = argparse.ArgumentParser(
        prog="rigtwin export",
        description="Export every raw CAN frame of a recording (MCAP or any CAN log) through "
                    "python-can's log writers (timestamps = receive times), or its decoded "
                    "signals as a table (one column per signal in physical units).",
        epilog="formats:\n" + formats + "\n" + EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("input", type=Path, metavar="IN", help="MCAP recording or CAN log")
    # mf4 offered even without its extra: choosing it then says what to install
    p.add_argument("--format", "-f", default=None, choices=sorted({*EXPORT_FORMATS, "mf4"}),
                   help="output format (default: from the -o suffix)")
    out = p.add_mutually_exclusive_group(required=True)
    out.add_argument("-o", "--output", type=Path, default=None, metavar="OUT",
                     help="output file")
    out.add_argument("--beside", action="store_true",
                     help="write IN with the format's suffix, beside the input (needs -f)")
    p.add_argument("--signals", action="store_true",
                   help="decoded signals instead of frames (-o .csv: signals-csv)")
    p.add_argument("--message", action="append", default=None, metavar="NAME",
                   help="signal export: only this DBC message (repeat for more)")
    add_dbc_argument(p)
    add_rig_argument(p)
    add_filter_argument(p)
    add_force_argument(p, "OUT")
    add_quiet_argument(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.beside and args.format is None:
        parser.error("--beside needs --format (the output's suffix comes from it)")
    if args.signals and args.format is None and args.output is not None \
            and args.output.suffix.lower() == ".csv":
        args.format = "signals-csv"
    return run_reporting_errors("export", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.canfilter import parse_filters
    from daq.errors import ConfigError
    from daq.export import EXPORT_FORMATS, export, format_for

    wants_mf4 = args.format == "mf4" or (args.format is None and args.output is not None
                                         and args.output.suffix.lower() == ".mf4")
    if wants_mf4 and "mf4" not in EXPORT_FORMATS:
        require_extra("asammdf", "mf4", "MF4 export")
    spec = format_for(args.format, args.output)
    if args.signals and spec.factory is not None:
        raise ConfigError(f"--signals: format {spec.name} holds frames; use -o .csv/.parquet "
                          "or -f signals-csv/parquet")
    what = "sample" if spec.factory is None else "frame"
    with progress_bar(f"export {args.input.name}", unit=what, quiet=args.quiet,
                      unit_scale=True) as update:
        out, count = export(args.input, spec.name, args.output, force=args.force,
                            dbc=rig_dbc(args.rig, args.dbc),
                            filters=parse_filters(args.can_filter), messages=args.message,
                            progress=update)
    print(f"exported {count} {what}s to {out}")
    return 0
