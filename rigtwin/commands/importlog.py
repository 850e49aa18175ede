"""``rigtwin import``: CAN logs (any format python-can reads) into rigtwin MCAP recordings."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from daq.outputs import add_force_argument
from rigtwin.commands._common import (
    add_dbc_argument,
    add_filter_argument,
    add_layout_argument,
    add_rig_argument,
    rig_dbc,
    run_reporting_errors,
)
from rigtwin.commands._progress import add_quiet_argument, progress_bar

EPILOG = """\
formats (by suffix, also gzipped: x.asc.gz): .asc .blf .log (candump -L) .csv (python-can)
  .trc .db (python-can SQLite) .mf4 (needs pip install 'python-can[mf4]')

examples:
  rigtwin import test.blf                          -> test.mcap beside it
  rigtwin import a.asc b.log --out-dir imported/   -> imported/a.mcap, imported/b.mcap
  rigtwin import rig.log -o t.mcap --dbc amps.dbc --channel-map can1=rig --filter 100:700

Every raw frame is kept with its log timestamp (rounded to 1 us, the formats' resolution),
decoded with the DBC and checked for counter gaps as a live recording is; the source file
name, its sha256, format and the DBC go into the rigtwin.test metadata ('rigtwin info').
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin import",
        description="Import CAN logs (Vector ASC/BLF, candump, python-can CSV/SQLite, PEAK TRC, "
                    "MF4) into rigtwin MCAP recordings: raw frames, decoded signals, events.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("logs", type=Path, nargs="+", metavar="LOG", help="CAN log file(s)")
    out = p.add_mutually_exclusive_group()
    out.add_argument("-o", "--output", type=Path, default=None, metavar="OUT.mcap",
                     help="output recording (one LOG only; default: LOG with .mcap)")
    out.add_argument("--out-dir", type=Path, default=None, metavar="DIR",
                     help="write each LOG's .mcap into DIR (default: beside the log)")
    add_dbc_argument(p)
    add_rig_argument(p)
    add_layout_argument(p)
    p.add_argument("--channel-map", action="append", default=None, metavar="LOG=NAME",
                   help="store frames of log channel LOG (e.g. 0 for ASC/BLF channel 1, can1) "
                        "as channel NAME; comma-separated or repeated")
    add_filter_argument(p)
    add_force_argument(p, "OUT")
    add_quiet_argument(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.output is not None and len(args.logs) > 1:
        parser.error("-o/--output takes one LOG; use --out-dir for several")
    return run_reporting_errors("import", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.canfilter import parse_filters
    from daq.errors import ConfigError
    from daq.logimport import default_output, import_log, parse_channel_map
    from daq.outputs import check_output

    filters = parse_filters(args.can_filter)
    cmap = parse_channel_map(args.channel_map)
    dbc = rig_dbc(args.rig, args.dbc)
    rates = None
    if args.rig is not None:
        from twin.analysis.rigfile import load_rig  # lazy: only commands given --rig need twin

        rates = dict(load_rig(args.rig).sample_rates_hz) or None
    outs = [args.output or default_output(log, args.out_dir) for log in args.logs]
    if len(set(outs)) != len(outs):
        dup = next(o for o in outs if outs.count(o) > 1)
        raise ConfigError(f"{dup}: two logs would be imported to the same file; use "
                          "--out-dir or rename one")
    for log, out in zip(args.logs, outs, strict=True):  # every name checked before any work
        check_output(out, force=args.force, inputs=(log,), what="import")
    for log, out in zip(args.logs, outs, strict=True):
        with progress_bar(f"import {log.name}", unit="frame", quiet=args.quiet,
                          unit_scale=True) as update:
            res = import_log(log, out, dbc=dbc, channel_map=cmap, filters=filters,
                             force=args.force, progress=update, sample_rates_hz=rates,
                             layout=args.layout)
        s = res.summary
        print(f"imported {s.frames} frames ({s.decoded} decoded, {s.dropped_total} dropped, "
              f"{s.unknown_frames} unknown ids) over {s.duration_s:.3f} s from {log} to "
              f"{res.output}")
    return 0

