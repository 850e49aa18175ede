"""Write the README's at-clunk figures from the code: ``python tools/readme_figures.py``.

Runs every variant of ``twin.experiments.clunk.VARIANTS`` (about 10 s) and replaces the block
between the markers below in README.md; ``--check`` only reports (exit 1) when the README differs.
``tests/twin/experiments/test_clunk.py`` compares the block with its own runs, so a change of the
model that moves the figures fails the tests until this script is rerun.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twin.experiments import clunk
from twin.experiments.clunk_outcome import README_BEGIN as BEGIN
from twin.experiments.clunk_outcome import README_END as END
from twin.experiments.clunk_outcome import markdown, outcome

README = Path(__file__).resolve().parents[1] / "README.md"


def replaced(text: str, block: str) -> str:
    head, sep, rest = text.partition(BEGIN)
    _, sep2, tail = rest.partition(END)
    if not sep or not sep2:
        raise SystemExit(f"{README}: markers {BEGIN!r} ... {END!r} not found")
    return f"{head}{BEGIN}\n{block}{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="report a stale README, change nothing")
    args = ap.parse_args(argv)
    block = markdown(outcome({name: clunk.run(name) for name in clunk.VARIANTS}))
    text = README.read_text()
    new = replaced(text, block)
    if new == text:
        print("README at-clunk figures are current")
        return 0
    if args.check:
        print("README at-clunk figures are stale: run python tools/readme_figures.py")
        return 1
    README.write_text(new)
    print(block, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
