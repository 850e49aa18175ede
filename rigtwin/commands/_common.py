"""What every subcommand shares: turning package errors into one line and an exit code."""

from __future__ import annotations

import sys
from collections.abc import Callable

from daq.errors import DaqError
from twin.errors import TwinError


def run_reporting_errors(name: str, run: Callable[[], int]) -> int:
    """Call ``run``; a DaqError/TwinError becomes ``rigtwin NAME: error: ...`` and exit 1,
    Ctrl-C before a command installed its own handlers becomes exit 130, never a traceback."""
    try:
        return run()
    except (DaqError, TwinError) as exc:
        print(f"rigtwin {name}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"rigtwin {name}: interrupted", file=sys.stderr)
        return 130
