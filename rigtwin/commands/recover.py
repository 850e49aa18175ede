"""``rigtwin recover``: rebuild a truncated (crashed) MCAP recording from its complete chunks."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from rigtwin.commands._common import run_reporting_errors
from rigtwin.commands._rewrite import rewrite_parser, run_rewrite


def build_parser() -> argparse.ArgumentParser:
    return rewrite_parser(
        "recover",
        "Rebuild a recording whose writer died (kill -9, power loss): every complete chunk is "
        "copied into a new, indexed file with a fresh summary; the torn tail (at most one chunk "
        "interval, <= 1 s) is lost.",
        input_metavar="IN.mcap", input_help="truncated recording",
        output_metavar="OUT.mcap",
        output_help="rebuilt recording (must not exist, and is never IN itself)")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("recover", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.recover import recover

    try:
        size: int | None = args.input.stat().st_size
    except OSError:  # recover() names the file and the problem
        size = None
    return run_rewrite("recover", args, recover, total=size, unit="B")
