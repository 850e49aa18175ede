"""``rigtwin recover``: rebuild a truncated (crashed) MCAP recording from its complete chunks."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from daq.outputs import add_force_argument
from rigtwin.commands._common import run_reporting_errors
from rigtwin.commands._progress import add_quiet_argument, progress_bar


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin recover",
        description="Rebuild a recording whose writer died (kill -9, power loss): every "
                    "complete chunk is copied into a new, indexed file with a fresh summary; "
                    "the torn tail (at most one chunk interval, <= 1 s) is lost.",
    )
    p.add_argument("input", type=Path, metavar="IN.mcap", help="truncated recording")
    p.add_argument("output", type=Path, metavar="OUT.mcap",
                   help="rebuilt recording (must not exist, and is never IN itself)")
    add_force_argument(p, "OUT")
    add_quiet_argument(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("recover", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.recover import recover

    try:
        size: int | None = args.input.stat().st_size
    except OSError:  # recover() names the file and the problem
        size = None
    with progress_bar("recover", total=size, unit="B", unit_scale=True,
                      quiet=args.quiet) as update:
        result = recover(args.input, args.output, force=args.force, progress=update)
    print(result.format())
    return 0
