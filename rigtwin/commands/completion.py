"""``rigtwin completion SHELL``: a shell completion script (shtab) for every command and option.

``rigtwin`` dispatches to one parser per command (:mod:`rigtwin.cli`); for completion the
parsers are gathered under one with a sub-command each, which shtab turns into a script.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence

import shtab

from rigtwin.commands._common import run_reporting_errors

SHELLS = ("bash", "zsh", "tcsh")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin completion",
        description="Print a shell completion script for rigtwin.",
        epilog="install:\n  rigtwin completion bash > ~/.local/share/bash-completion/completions/"
               "rigtwin\n  rigtwin completion zsh > ~/.zfunc/_rigtwin   (fpath+=~/.zfunc)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("shell", choices=SHELLS)
    return p


def full_parser() -> argparse.ArgumentParser:
    """One parser with every registered command as a sub-command (for completion only)."""
    from rigtwin.cli import COMMANDS  # lazy: rigtwin.cli lists this module in its registry

    top = argparse.ArgumentParser(prog="rigtwin")
    top.add_argument("--version", action="store_true")
    subs = top.add_subparsers(dest="command")
    for name, (module, text) in COMMANDS.items():
        if name == "completion":
            sub = build_parser()
        else:
            sub = importlib.import_module(module).build_parser()
        subs.add_parser(name, parents=[sub], add_help=False, help=text,
                        description=sub.description)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        print(shtab.complete(full_parser(), shell=args.shell))
        return 0

    return run_reporting_errors("completion", run)
