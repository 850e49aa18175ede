"""``rigtwin record``: record CAN traffic to MCAP, optionally triggered on the mass release."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rigtwin.commands._common import (
    add_filter_argument,
    add_layout_argument,
    add_rig_argument,
    chunk_seconds,
    int_in,
    mass_kg,
    positive_float,
    positive_int,
    rig_trigger_fields,
    run_reporting_errors,
    test_id_int,
    trigger_post_seconds,
    trigger_pre_seconds,
    wall_seconds,
)

EPILOG = """\
examples:
  rigtwin record -i socketcan -c vcan0 -o test.mcap              record until Ctrl-C
  rigtwin record -i socketcan -c can0 -b 1000000 -o t.mcap --duration 30
  rigtwin record -c vcan0 -o drop.mcap --trigger any --pre 1 --post 5 \\
      --test-id 12 --experiment drop --mass-left 10 --mass-right 10 --operator kim
  rigtwin record -c vcan0 -o slow.mcap --sample-rate STRAIN=200 --sample-rate ACCEL=200
  CAN_INTERFACE=virtual CAN_CHANNEL=rig rigtwin record -o t.mcap --filter 100:700

Without -i (and no --config) the bus comes from python-can's configuration as
'python -m can.logger' takes it (CAN_INTERFACE/CAN_CHANNEL/CAN_BITRATE, ~/.canrc),
else socketcan vcan0. --filter ID:MASK keeps the frames python-can's filter passes (in the
kernel on socketcan; ID~MASK inverts).

Without --trigger everything is recorded until SIGINT/SIGTERM or --duration. With --trigger the
recorder arms on the torsion-bar release (magnet falling edge in RIG_STATUS, 'release'), on the
bar-end accelerometer exceeding --accel-threshold ('accel'), or whichever comes first ('any').
--mode single writes one file per trigger (OUT, then OUT-002.mcap, ...) holding --pre seconds
before and --post seconds after; --mode continuous records everything and marks each trigger.
Chunks are closed (and fdatasync'd) every --chunk-interval seconds, so a crash or power cut loses
at most that much; rebuild a crashed file with 'rigtwin recover'. An existing OUT is never
replaced without --force; every name is checked before the trigger is armed. SIGINT, SIGTERM
and SIGHUP stop cleanly: the frames already received are written, then the file is closed.
"""


#: default pre-trigger time of a rocking test: a few hand cycles at ~1.4 Hz and the rest before
ROCKING_PRE_S = 6.0


def build_parser() -> argparse.ArgumentParser:
    from daq.bus import add_bus_arguments
    from daq.outputs import add_force_argument

    p = argparse.ArgumentParser(
        prog="rigtwin record",
        description="Record every CAN frame (raw) and the DBC-decoded signals to an MCAP file.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bus_arguments(p)
    add_filter_argument(p)
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.mcap",
                   help="output MCAP file")
    add_force_argument(p, "recordings (OUT and, with --trigger, OUT-NNN.mcap)")
    p.add_argument("--dbc", type=Path, default=None,
                   help="DBC file (default: the rig file's, else dbc/rig.dbc)")
    add_rig_argument(p)
    p.add_argument("--duration", type=wall_seconds, default=None, metavar="S",
                   help="stop after S seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--sample-rate", action="append", default=[], metavar="MSG=HZ",
                   help="override a node's nominal sample rate (repeatable)")
    p.add_argument("--rcvbuf", type=int_in(0, 2**31 - 1), default=8 * 1024 * 1024, metavar="BYTES",
                   help="socketcan receive buffer to request, as candump -r "
                        "(default: %(default)s; 0 keeps the kernel default)")
    p.add_argument("--chunk-interval", type=chunk_seconds, default=0.5, metavar="S",
                   help="longest time an MCAP chunk stays open, <= 1 s (default: %(default)s)")
    add_layout_argument(p)
    t = p.add_argument_group("trigger (like a Vector logging block)")
    t.add_argument("--trigger", choices=("release", "accel", "any"), default=None,
                   help="arm on the mass release; omitted: record everything")
    t.add_argument("--pre", type=trigger_pre_seconds, default=None, metavar="S",
                   help="pre-trigger time kept (default: 1 s; 6 s with --experiment rocking, "
                        "so the file holds the rocking and the rest before the hands go on)")
    t.add_argument("--post", type=trigger_post_seconds, default=5.0, metavar="S",
                   help="post-trigger time kept (default: %(default)s s)")
    t.add_argument("--mode", choices=("single", "continuous"), default="single",
                   help="one file per trigger, or one continuous file with trigger marks "
                        "(default: %(default)s)")
    t.add_argument("--accel-threshold", type=positive_float, default=50.0, metavar="M_PER_S2",
                   help="|a| of a bar-end accelerometer that fires 'accel' (default: %(default)s)")
    t.add_argument("--max-triggers", type=positive_int, default=None, metavar="N",
                   help="stop after N triggers (default: keep re-arming)")
    m = p.add_argument_group("test metadata (stored in the file)")
    m.add_argument("--test-id", type=test_id_int, default=None, metavar="N")
    m.add_argument("--experiment", default="", metavar="NAME")
    m.add_argument("--operator", default="", metavar="NAME")
    m.add_argument("--mass-left", type=mass_kg, default=None, metavar="KG")
    m.add_argument("--mass-right", type=mass_kg, default=None, metavar="KG")
    m.add_argument("--notes", default="", metavar="TEXT")
    m.add_argument("--test-config", type=Path, default=None, metavar="FILE.json",
                   help="extra test configuration (JSON) merged into the test-config attachment")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("record", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    import json

    from daq.bus import RigBus, bus_config_from_args
    from daq.codec import parse_sample_rates
    from daq.errors import ConfigError
    from daq.recorder import Recorder, TestMetadata, print_progress, record_bus
    from daq.schema import DEFAULT_DBC
    from daq.trigger import TriggerConfig

    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration must be > 0 s, got {args.duration}")
    rates = parse_sample_rates(args.sample_rate)
    rig = None
    if args.rig is not None:
        from twin.analysis.rigfile import load_rig  # lazy: only with --rig

        rig = load_rig(args.rig)
    dbc = args.dbc or DEFAULT_DBC
    rig_info: dict[str, object] = {}
    if rig is not None:
        dbc = args.dbc or rig.dbc_path
        rates = {**rig.sample_rates_hz, **rates}  # --sample-rate over the rig file
        rig_info = {"rig": rig.describe()}
    trigger = None
    if args.trigger is not None:
        pre = args.pre if args.pre is not None else ROCKING_PRE_S if (
            args.experiment == "rocking") else 1.0
        names: dict[str, Any] = {"accel_threshold_m_per_s2": args.accel_threshold,
                                 **rig_trigger_fields(rig, args.accel_threshold)}
        trigger = TriggerConfig(source=args.trigger, pre_s=pre, post_s=args.post,
                                mode=args.mode, max_triggers=args.max_triggers, **names)
    extra: dict[str, object] = {}
    if args.test_config is not None:
        try:
            extra = dict(json.loads(args.test_config.read_text()))
        except (OSError, ValueError, TypeError) as exc:
            raise ConfigError(f"{args.test_config}: cannot read test config: {exc}") from exc
    meta = TestMetadata(test_id=args.test_id, experiment=args.experiment, operator=args.operator,
                        mass_left_kg=args.mass_left, mass_right_kg=args.mass_right,
                        notes=args.notes)
    config = bus_config_from_args(args)
    with RigBus(config, rcvbuf_bytes=args.rcvbuf or None) as bus:
        extra = {"bus": {k: str(v) for k, v in bus.config.resolve().items()}, **rig_info,
                 **extra}
        recorder = Recorder(args.output, dbc=dbc, metadata=meta,
                            trigger=trigger, sample_rates_hz=rates, channel=bus.channel,
                            config=extra, chunk_interval_s=args.chunk_interval,
                            force=args.force, layout=args.layout)
        with recorder:
            if not args.quiet:
                arm = f", trigger {args.trigger} ({args.mode})" if trigger else ""
                print(f"recording {bus.channel_info} -> {args.output}{arm}; Ctrl-C stops",
                      file=sys.stderr)
            summary = record_bus(bus, recorder, duration_s=args.duration,
                                 progress=None if args.quiet else print_progress)
            if not args.quiet and sys.stderr.isatty():
                sys.stderr.write("\n")  # end the in-place progress line
    print(summary.format())
    return 0
