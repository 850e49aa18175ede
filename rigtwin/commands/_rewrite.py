"""The shape of the commands that rewrite one recording into a new file (recover, upgrade).

Both take IN and OUT, ``--force`` and ``--quiet``, run one daq function under a progress bar and
print the one-line report of its result; only the wording, the function and the bar's total differ.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from daq.outputs import add_force_argument
from rigtwin.commands._progress import add_quiet_argument, progress_bar


class _Report(Protocol):
    def format(self) -> str: ...


#: ``rewrite(input, output, force=..., progress=...)``, as daq.recover.recover and
#: daq.mcapupgrade.upgrade are called
Rewrite = Callable[..., _Report]


def rewrite_parser(name: str, description: str, *, input_metavar: str, input_help: str,
                   output_metavar: str, output_help: str) -> argparse.ArgumentParser:
    """``rigtwin NAME IN OUT [--force] [-q]``; ``--force`` names OUT by its metavar's stem."""
    p = argparse.ArgumentParser(prog=f"rigtwin {name}", description=description)
    p.add_argument("input", type=Path, metavar=input_metavar, help=input_help)
    p.add_argument("output", type=Path, metavar=output_metavar, help=output_help)
    add_force_argument(p, output_metavar.split(".")[0])
    add_quiet_argument(p)
    return p


def run_rewrite(name: str, args: argparse.Namespace, rewrite: Rewrite, *, total: int | None,
                unit: str) -> int:
    """Run ``rewrite`` from ``args.input`` to ``args.output`` under a bar of ``total`` units."""
    with progress_bar(name, total=total, unit=unit, unit_scale=True,
                      quiet=args.quiet) as update:
        result = rewrite(args.input, args.output, force=args.force, progress=update)
    print(result.format())
    return 0
