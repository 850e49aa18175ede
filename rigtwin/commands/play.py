"""``rigtwin play``: play the raw frames of an MCAP recording onto a CAN bus, original timing."""

from __future__ import annotations

import argparse
import json
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from rigtwin.commands._common import (
    add_filter_argument,
    float_in,
    nonneg_float,
    run_reporting_errors,
    wall_seconds,
)
from rigtwin.commands._progress import add_quiet_argument, progress_bar

EPILOG = """\
examples:
  rigtwin play test.mcap                               onto socketcan vcan0 (the rig default)
  rigtwin play test.mcap -i socketcan -c can0 -b 1000000 --rate 0.5
  rigtwin play test.mcap --start-offset 1.0 --duration 2.0 --ids 110,120
  rigtwin play test.mcap -i virtual -c demo --loop --exclude-ids 300 --json
  rigtwin play rig.blf --filter 100:700                  a CAN log; ids 100-1FF only

Frames are scheduled on absolute times (frame k at start + (t_k - t_0) / rate), sleeping until
0.2 ms before each frame and spinning the rest, so errors never accumulate. Ids are hex
(as candump/canplayer); --ids 110 is --filter 110:1FFFFFFF. Without -i the bus comes from
python-can's configuration (CAN_INTERFACE, ~/.canrc...), else socketcan vcan0. The report
gives the timing error (actual send - scheduled) per frame as p50/p99/max. Ctrl-C stops and
still prints the report.
"""


def build_parser() -> argparse.ArgumentParser:
    from daq.bus import add_bus_arguments

    p = argparse.ArgumentParser(
        prog="rigtwin play",
        description="Play the raw CAN frames of a recording (MCAP or a CAN log: .asc .blf "
        ".log .csv .trc .db .mf4) onto a bus, like canplayer and 'ros2 bag play'.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("input", type=Path, metavar="IN", help="recording or CAN log to play")
    add_bus_arguments(p)
    p.add_argument("--rate", type=float_in(1e-3, 1e3), default=1.0, metavar="F",
                   help="playback speed factor: 2 plays twice as fast (default: %(default)s)")
    p.add_argument("--loop", action="store_true", help="play again and again until Ctrl-C")
    p.add_argument("--start-offset", type=nonneg_float, default=0.0, metavar="S",
                   help="skip the first S seconds of the recording (default: %(default)s)")
    p.add_argument("--duration", type=wall_seconds, default=None, metavar="S",
                   help="play only S seconds of the recording (default: to the end)")
    ids = p.add_mutually_exclusive_group()
    ids.add_argument("--ids", default=None, metavar="ID,ID...",
                     help="play only these ids (hex, e.g. 110,120)")
    ids.add_argument("--exclude-ids", default=None, metavar="ID,ID...",
                     help="play every id except these (hex)")
    add_filter_argument(p)
    p.add_argument("--realtime", action="store_true",
                   help="play from a SCHED_FIFO thread where permitted (as 'chrt -f 10'), so "
                        "other load cannot delay frames")
    p.add_argument("--json", action="store_true", help="print the timing report as JSON")
    add_quiet_argument(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("play", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from daq.bus import RigBus, bus_config_from_args
    from daq.canfilter import parse_filters
    from daq.play import PlayConfig, Player, parse_ids

    config = PlayConfig(
        rate=args.rate,
        loop=args.loop,
        start_offset_s=args.start_offset,
        duration_s=args.duration,
        include_ids=parse_ids(args.ids),
        exclude_ids=parse_ids(args.exclude_ids) or frozenset(),
        realtime=args.realtime,
        can_filter=parse_filters(args.can_filter),
    )
    # the filter selects what is played, not what the (send-only) bus would receive
    bus_config = replace(bus_config_from_args(args), filters=parse_filters(None))
    with RigBus(bus_config) as bus, Player(args.input, bus.bus, config) as rp:
        old = {}
        if threading.current_thread() is threading.main_thread():

            def _stop(signum: int, frame: FrameType | None) -> None:
                rp.stop()

            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, _stop)
        try:
            # frames sent of the total, and the frame rate (on a terminal, see _progress)
            with progress_bar("play", total=rp.expected_frames, unit="frame",
                              unit_scale=True, quiet=args.quiet) as update:
                report = rp.run(progress=update)
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
    if args.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        print(report.format())
    return 0
