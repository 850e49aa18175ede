"""``rigtwin upgrade``: convert a format 1 (JSON) recording to format 2 (protobuf)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from daq.outputs import add_force_argument
from rigtwin.commands._common import run_reporting_errors
from rigtwin.commands._progress import add_quiet_argument, progress_bar


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin upgrade",
        description="Convert a recording of format 1 (JSON messages) to format 2 (protobuf, "
                    "what 'rigtwin record' writes now): the same frames, samples, events, "
                    "attachments and metadata, streamed in one pass.",
    )
    p.add_argument("input", type=Path, metavar="OLD.mcap", help="format 1 recording")
    p.add_argument("output", type=Path, metavar="NEW.mcap",
                   help="format 2 copy (must not exist, and is never OLD itself)")
    add_force_argument(p, "NEW")
    add_quiet_argument(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("upgrade", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.mcapio import McapSource
    from daq.mcapupgrade import upgrade

    with McapSource(args.input) as src:
        stats = src.summary.statistics
        total = int(stats.message_count) if stats else None
    with progress_bar("upgrade", total=total, unit="msg", unit_scale=True,
                      quiet=args.quiet) as update:
        result = upgrade(args.input, args.output, force=args.force, progress=update)
    print(result.format())
    return 0
