"""``rigtwin export``: write a recording's raw frames as candump/asc/blf/csv via python-can."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from daq.extras import require_extra
from daq.outputs import add_force_argument
from rigtwin.commands._common import run_reporting_errors


def build_parser() -> argparse.ArgumentParser:
    from daq.export import EXPORT_FORMATS

    formats = "\n".join(f"  {f.name:<8} {f.suffix:<5} {f.description}"
                        for f in EXPORT_FORMATS.values())
    p = argparse.ArgumentParser(
        prog="rigtwin export",
        description="Export every raw CAN frame of an MCAP recording through python-can's "
                    "log writers (timestamps = receive times).",
        epilog="formats:\n" + formats,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("input", type=Path, metavar="IN.mcap")
    # mf4 offered even without its extra: choosing it then says what to install
    p.add_argument("--format", "-f", required=True, choices=sorted({*EXPORT_FORMATS, "mf4"}),
                   help="output format")
    p.add_argument("-o", "--output", type=Path, default=None, metavar="OUT",
                   help="output file (default: IN with the format's suffix)")
    add_force_argument(p, "OUT")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("export", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.export import EXPORT_FORMATS, export

    if args.format == "mf4" and "mf4" not in EXPORT_FORMATS:
        require_extra("asammdf", "mf4", "MF4 export")
    out, count = export(args.input, args.format, args.output, force=args.force)
    print(f"exported {count} frames to {out}")
    return 0
