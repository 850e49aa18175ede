"""Progress bars for long work (tqdm on stderr): shown on a terminal, silent when stderr is not
a TTY or with ``--quiet``.

The packages below the CLI (``daq``, ``twin``, ``emulator``) never print; their long-running
functions take a ``progress: Callable[[int], None] | None`` callback (called with the number of
units done since the last call) and the command hands in the ``update`` of a bar::

    with progress_bar("import", total=n_frames, unit="frame", quiet=args.quiet) as update:
        import_log(path, out, progress=update)
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO

from tqdm import tqdm

Update = Callable[[int], None]


def add_quiet_argument(parser: argparse.ArgumentParser) -> None:
    """``-q/--quiet``: no progress bar or progress line (errors are still printed)."""
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bar (it is also off when stderr is not a terminal)")


def shown(quiet: bool, stream: TextIO | None = None) -> bool:
    """Whether a bar would be drawn: not quiet and the stream is a terminal."""
    s = sys.stderr if stream is None else stream
    return not quiet and hasattr(s, "isatty") and s.isatty()


@contextmanager
def progress_bar(desc: str, *, total: float | None = None, unit: str = "it",
                 quiet: bool = False, unit_scale: bool = False,
                 stream: TextIO | None = None) -> Iterator[Update]:
    """A bar named ``desc`` over ``total`` units (None: a counter with a rate); yields
    ``update(n)``. Closed (and its line finished) on exit, also on an error or Ctrl-C."""
    s = sys.stderr if stream is None else stream
    bar = tqdm(total=total, desc=desc, unit=unit, unit_scale=unit_scale, file=s,
               disable=not shown(quiet, s), dynamic_ncols=True, leave=True)
    try:
        yield bar.update
    finally:
        bar.close()
