"""The ``rigtwin`` command line: a thin dispatcher over one module per subcommand.

Subcommand modules are imported lazily so that ``rigtwin play`` does not pay for scipy and
``rigtwin simulate`` does not pay for python-can.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence

from rigtwin import __version__

# Explicit registry: name -> (module, one-line help). Never discovered by scanning.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("rigtwin.commands.demo", "the main job: emulated test recorded over CAN, replayed"),
    "modes": ("rigtwin.commands.modes", "modal analysis of a model in a contact state"),
    "simulate": ("rigtwin.commands.simulate", "simulate a registered experiment"),
    "sweep": ("rigtwin.commands.sweep", "clunk maps: an experiment over parameter grids"),
    "model": ("rigtwin.commands.model", "export a model for independent checking"),
    "record": ("rigtwin.commands.record", "record CAN traffic to MCAP (optionally triggered)"),
    "play": ("rigtwin.commands.play", "play a recording (MCAP or CAN log) onto a CAN bus"),
    "emulate": ("rigtwin.commands.emulate", "put an emulated rig test on a CAN bus"),
    "recover": ("rigtwin.commands.recover", "rebuild a truncated MCAP recording"),
    "export": ("rigtwin.commands.export",
               "export a recording's frames (candump/asc/blf/csv/trc/db) or signals (csv/parquet)"),
    "import": ("rigtwin.commands.importlog",
               "import CAN logs (asc, blf, candump, csv, trc, db, mf4) to MCAP"),
    "info": ("rigtwin.commands.info", "summarise a recording (MCAP or CAN log)"),
    "upgrade": ("rigtwin.commands.upgrade", "convert a format 1 (JSON) recording to format 2"),
    "replay": ("rigtwin.commands.replay",
               "run the twin against a recording: dashboard (.rrd), report, summary"),
    "identify": ("rigtwin.commands.identify",
                 "fit rig parameters (friction, damping, lash...) to recorded tests"),
    "live": ("rigtwin.commands.live", "record a live test and run the twin and dashboard in step"),
    "view": ("rigtwin.commands.view", "open a dashboard .rrd (native, or web on 127.0.0.1)"),
    "completion": ("rigtwin.commands.completion", "print a bash/zsh/tcsh completion script"),
}


def _usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = [
        f"usage: rigtwin [--version] COMMAND [ARGS...]   (rigtwin {__version__})",
        "",
        "Digital twin of a driveline clunk test rig with CAN acquisition, recording and replay.",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    lines += ["", "Run 'rigtwin COMMAND --help' for the options of one command."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0 if args else 2
    if args[0] == "--version":
        print(f"rigtwin {__version__}")
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"rigtwin: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    # The twin's matrices are small (tens of DOF): BLAS threads only wait for each other, and
    # on a busy machine a threaded 10 x 20,000 product took 25x the CPU of a single-threaded
    # one. Set before numpy loads OpenBLAS; an explicit setting wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    module = importlib.import_module(COMMANDS[name][0])
    try:
        code: int = module.main(rest)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except BrokenPipeError:
        # output piped into e.g. `head`: stop quietly, as cat and candump do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print(f"rigtwin {name}: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
