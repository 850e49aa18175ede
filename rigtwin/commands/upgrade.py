"""``rigtwin upgrade``: convert a format 1 (JSON) recording to format 2 (protobuf)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from rigtwin.commands._common import run_reporting_errors
from rigtwin.commands._rewrite import rewrite_parser, run_rewrite


def build_parser() -> argparse.ArgumentParser:
    return rewrite_parser(
        "upgrade",
        "Convert a recording of format 1 (JSON messages) to format 2 (protobuf, what 'rigtwin "
        "record' writes now): the same frames, samples, events, attachments and metadata, "
        "streamed in one pass.",
        input_metavar="OLD.mcap", input_help="format 1 recording",
        output_metavar="NEW.mcap",
        output_help="format 2 copy (must not exist, and is never OLD itself)")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("upgrade", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.mcapio import McapSource
    from daq.mcapupgrade import upgrade

    with McapSource(args.input) as src:
        stats = src.summary.statistics
        total = int(stats.message_count) if stats else None
    return run_rewrite("upgrade", args, upgrade, total=total, unit="msg")
