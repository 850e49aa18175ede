"""``rigtwin emulate``: put an emulated rig test (status, release, strain, accel) on a CAN bus."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from rigtwin.commands._common import (
    MAX_EMULATED_PHASE_S,
    add_layout_argument,
    add_rig_argument,
    float_in,
    rig_trigger_fields,
    run_reporting_errors,
    seed_int,
    test_id_int,
    trigger_post_seconds,
    trigger_pre_seconds,
)
from rigtwin.commands._progress import add_quiet_argument, progress_bar

if TYPE_CHECKING:
    from emulator.rig import RigEmulator

_PHASE_S = float_in(0.0, MAX_EMULATED_PHASE_S, lo_open=True)

FAULTS = ("drop", "unknown-burst", "bad-dlc", "counter-jump")

EPILOG = """\
examples:
  rigtwin emulate                                      mass-release-2 on socketcan vcan0
  rigtwin emulate --experiment mass-release-1 --seed 7 --pre 1 --post 3
  rigtwin emulate -i virtual -c demo --experiment rocking --json
  rigtwin emulate --rate-scale 0.1 --fault drop --fault counter-jump   (slow VM)
  rigtwin emulate --bridge-sign -1 --status-lead-ms 3 --accel-noise 0.15 --prop-joint-lash 1.5 \
      --truth-json truth.json     (a "foreign" rig; truth.json holds every hidden value)

The test is simulated first (the emulator's own rig, not the twin: splines with lash, stiffening
tyres, stick-slip friction at the rollers; --seed N picks rig N, 0 the nominal one; then sensor
gains/offsets/noise/quantisation/delay and an accelerometer resonance), then streamed in real
time: RIG_STATUS at 50 Hz, STRAIN and ACCEL at 2 kHz with rolling counters. The magnets release
at --pre seconds (the masses drop --status-lead-ms later). With --rate-scale F every message
is sent F times as often as its DBC rate (counters still +1 per frame, samples at the real
sample times): record it with
'rigtwin record --sample-rate STRAIN=<2000F> --sample-rate ACCEL=<2000F> --sample-rate
RIG_STATUS=<50F>'. Faults are injected after the release; the report lists each one.
"""


def build_parser() -> argparse.ArgumentParser:
    from daq.bus import add_bus_arguments
    from daq.outputs import add_force_argument
    from emulator.plant import EXPERIMENTS

    p = argparse.ArgumentParser(
        prog="rigtwin emulate",
        description="Emulate the rig's sensor nodes and controller on a CAN bus in real time.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bus_arguments(p)
    p.add_argument("--experiment", choices=sorted(EXPERIMENTS), default="mass-release-2",
                   help="test to emulate (default: %(default)s)")
    p.add_argument("--seed", type=seed_int, default=0,
                   help="rig number (0: the nominal rig; others a seeded spread) and sensor seed "
                        "(default: %(default)s)")
    p.add_argument("--pre", type=float_in(0.0, MAX_EMULATED_PHASE_S), default=None, metavar="S",
                   help="hold time before the release (default: 2 s; rocking: the rocking "
                        "plus 0.5 s of rest before the hands go on)")
    p.add_argument("--post", type=_PHASE_S, default=5.0, metavar="S",
                   help="time after the release (default: %(default)s s)")
    p.add_argument("--rate-scale", type=float_in(1e-3, 1e3), default=1.0, metavar="F",
                   help="send every message at F times its DBC rate (default: %(default)s)")
    p.add_argument("--fault", action="append", choices=FAULTS, default=[],
                   help="inject a fault after the release (repeatable)")
    p.add_argument("--test-id", type=test_id_int, default=1, metavar="N",
                   help="test id in RIG_STATUS (default: %(default)s)")
    r = p.add_argument_group("recording (emulator and recorder in one process)")
    r.add_argument("--record", type=Path, default=None, metavar="OUT.mcap",
                   help="also record the test from the same bus, triggered on the release")
    r.add_argument("--record-pre", type=trigger_pre_seconds, default=None, metavar="S",
                   help="pre-trigger time of the recording (default: 1 s; rocking: all of "
                        "--pre, so the file holds the rocking and the rest before it)")
    r.add_argument("--record-post", type=trigger_post_seconds, default=None, metavar="S",
                   help="post-trigger time of the recording (default: --post)")
    r.add_argument("--operator", default="rigtwin emulate", metavar="NAME",
                   help="operator stored in the recording (default: %(default)s)")
    add_layout_argument(r)
    add_force_argument(r, "recordings and truth files")
    add_rig_argument(p)  # the frames go out in the rig's DBC; --record decodes with it
    p.add_argument("--no-cache", action="store_true",
                   help="always simulate; by default computed tests are kept in "
                        "$XDG_CACHE_HOME/rigtwin/emulator (~/.cache/rigtwin/emulator)")
    p.add_argument("--realtime", action="store_true",
                   help="send from a SCHED_FIFO thread where permitted (as 'chrt -f 10')")
    h = p.add_argument_group("the rig and its sensors (hidden from the twin)")
    h.add_argument("--bridge-sign", type=int, choices=(1, -1), default=1,
                   help="-1: every strain bridge wired the other way (negative under load)")
    h.add_argument("--status-lead-ms", type=float_in(-50.0, 50.0), default=0.0, metavar="MS",
                   help="the RIG_STATUS magnet edge comes MS before the masses drop "
                        "(default: %(default)s)")
    h.add_argument("--accel-noise", type=float_in(0.0, 100.0), default=None, metavar="M/S2",
                   help="accelerometer noise, rms (default: 0.3)")
    h.add_argument("--prop-joint-lash", type=float_in(0.0, 10.0), default=None, metavar="DEG",
                   help="lash in the propeller-shaft joint (default: the rig's own, none)")
    h.add_argument("--friction-scale", type=float_in(0.0, 100.0), default=1.0, metavar="F",
                   help="scale the roller friction and stiction (default: %(default)s)")
    h.add_argument("--truth-json", type=Path, default=None, metavar="FILE",
                   help="write the hidden truth (every rig and sensor value, the true drop "
                        "instant) as JSON; refused if FILE exists unless --force")
    p.add_argument("--json", action="store_true", help="print the ground-truth report as JSON")
    add_quiet_argument(p)
    return p


def plan_with_progress(emu: RigEmulator, quiet: bool) -> int:
    """Compute the emulator's plan (the plant simulation, seconds) under a bar; its frames."""
    from emulator.rig import PLAN_STEPS

    with progress_bar("plan", total=PLAN_STEPS, unit="step", quiet=quiet) as update:
        return len(emu.plan(progress=update))


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _default_times(args)
    return run_reporting_errors("emulate", lambda: _run(args))


def _default_times(args: argparse.Namespace) -> None:
    """A rocking test needs its hands-on phase and some rest before it on the bus and in the
    file, or neither the replay nor the live twin can fit the hands."""
    from emulator.plant import EXPERIMENTS as TESTS

    rocking_s = TESTS[args.experiment].rocking_duration_s
    if args.pre is None:
        args.pre = rocking_s + 0.5 if rocking_s else 2.0
    if args.record_pre is None:
        wall_pre = (args.pre + 0.1) / args.rate_scale if args.rate_scale > 0 else args.pre
        args.record_pre = wall_pre if rocking_s else 1.0


def _run(args: argparse.Namespace) -> int:
    from daq.bus import RigBus, bus_config_from_args
    from daq.outputs import check_output
    from daq.recorder import STOP_SIGNALS
    from emulator.plant import PlantParams
    from emulator.rig import EmulatorConfig, RigEmulator, sample_rate_overrides

    if args.record is not None:  # before simulating and sending: a test is never lost to it
        check_output(args.record, force=args.force, what="recording")
    if args.truth_json is not None:
        check_output(args.truth_json, force=args.force, what="truth file")

    config = EmulatorConfig(
        experiment=args.experiment,
        seed=args.seed,
        pre_s=args.pre,
        post_s=args.post,
        rate_scale=args.rate_scale,
        faults=tuple(args.fault),
        test_id=args.test_id,
        realtime=args.realtime,
        cache_dir=None if args.no_cache else plan_cache_dir(),
        sensor=_sensor(args),
        plant=PlantParams(prop_joint_lash_deg=args.prop_joint_lash,
                          friction_scale=args.friction_scale),
    )
    rig = None
    if args.rig is not None:
        from twin.analysis.rigfile import load_rig  # lazy: only with --rig

        rig = load_rig(args.rig)
    args.rig_description = rig
    with RigBus(bus_config_from_args(args)) as bus:
        tx: Any = bus.bus
        if rig is not None:
            from twin.analysis.rigframes import TranslatingBus  # lazy: only with --rig

            tx = TranslatingBus(bus.bus, rig)
        emu = RigEmulator(tx, config)
        with emu:
            print(f"simulating {args.experiment} (seed {args.seed}) ...", file=sys.stderr)
            n = plan_with_progress(emu, args.quiet)
            wall = (args.pre + args.post) / args.rate_scale
            print(f"sending {n} frames on {bus.channel_info} over {wall:.1f} s; release at "
                  f"{args.pre / args.rate_scale:.1f} s; Ctrl-C stops", file=sys.stderr)
            if args.rate_scale != 1.0:
                rates = " ".join(f"--sample-rate {k}={v:g}"
                                 for k, v in sample_rate_overrides(args.rate_scale).items())
                print(f"record with: {rates}", file=sys.stderr)
            old = {}
            stop = threading.Event()
            if threading.current_thread() is threading.main_thread():

                def _stop(signum: int, frame: FrameType | None) -> None:
                    stop.set()  # the recorder (if any) keeps what it has and closes its file
                    emu.close()

                for sig in STOP_SIGNALS:
                    old[sig] = signal.signal(sig, _stop)
            try:
                record = args.record is not None
                report = _run_and_record(args, bus, emu, stop) if record else emu.run()
            finally:
                for sig, handler in old.items():
                    signal.signal(sig, handler)
    if args.truth_json is not None:
        _write_truth(args.truth_json, emu.ground_truth(report).to_dict(), args.force)
    if args.json:
        print(json.dumps(report.summary(), indent=2))
    else:
        s = report.summary()
        err = s["send_error_s"]
        print(f"sent {s['frames_sent']} frames of {s['experiment']} (seed {s['seed']}, test id "
              f"{s['test_id']}) over {s['duration_s']:.3f} s"
              + ("" if report.completed else " (stopped early)"))
        print(f"release at {report.release_t_ns / 1e9:.6f} s; send error p50 "
              f"{err['p50'] * 1e6:.0f} µs, p99 {err['p99'] * 1e6:.0f} µs, max "
              f"{err['max'] * 1e6:.0f} µs")
        for f in s["faults"]:
            print(f"fault {f['kind']} at {f['t_s']:.4f} s: {f['detail']}")
        if report.stalled:
            print("warning: the sender stalled for more than half a counter wrap; a receiver "
                  "may count lost wraps", file=sys.stderr)
    return 0


def _run_and_record(args: argparse.Namespace, bus: Any, emu: Any, stop: Any) -> Any:
    """Stream in a thread and record from a second handle on the same bus (main thread)."""
    from daq.bus import RigBus, bus_config_from_args
    from daq.play import enter_realtime, leave_realtime
    from daq.recorder import Recorder, TestMetadata, record_bus
    from daq.schema import DEFAULT_DBC
    from daq.trigger import TriggerConfig
    from emulator.rig import sample_rate_overrides

    post = args.post if args.record_post is None else args.record_post
    rig = args.rig_description
    names = rig_trigger_fields(rig, 50.0)
    trigger: TriggerConfig | None = TriggerConfig(
        source="any", pre_s=args.record_pre, post_s=post, mode="single", max_triggers=1,
        **names)
    if rig is not None and not names:  # nothing to trigger on: the whole test is recorded
        trigger = None
    meta = TestMetadata(test_id=args.test_id, experiment=args.experiment,
                        operator=args.operator, mass_left_kg=emu.test.mass_left_kg,
                        mass_right_kg=emu.test.mass_right_kg,
                        notes=f"emulated by rigtwin emulate, seed {args.seed}")
    rates = sample_rate_overrides(args.rate_scale) if args.rate_scale != 1.0 else None
    dbc = DEFAULT_DBC
    if rig is not None:  # the rig's own messages, at the emulator's rate scale
        dbc = rig.dbc_path
        rates = {m: hz * args.rate_scale for m, hz in rig.sample_rates_hz.items()}
    extra = {"emulator": {"experiment": args.experiment, "seed": args.seed, "pre_s": args.pre,
                          "post_s": args.post, "rate_scale": args.rate_scale,
                          "faults": list(args.fault)},
             **({"rig": rig.describe()} if rig is not None else {})}
    with RigBus(bus_config_from_args(args)) as rx:
        recorder = Recorder(args.record, dbc=dbc, metadata=meta, trigger=trigger,
                            sample_rates_hz=rates,
                            channel=rx.channel, config=extra, force=args.force,
                            layout=args.layout)
        with recorder:
            emu.start()
            wall = (args.pre + args.post) / args.rate_scale + 1.0
            # the receiving thread holds the GIL most of the time; preempted while holding it,
            # it would stall the (realtime) sender too
            old_policy = enter_realtime() if args.realtime else None
            try:
                # stopped (or ended) before the release: the buffer is kept, not dropped
                summary = record_bus(rx, recorder, duration_s=wall, stop=stop,
                                     handle_signals=False, keep_untriggered=True)
            finally:
                if old_policy is not None:
                    leave_realtime(old_policy)
        report = emu.wait(timeout=wall + 10)
    print(summary.format(), file=sys.stderr)
    return report


def _sensor(args: argparse.Namespace) -> Any:
    import dataclasses

    from emulator.sensors import SensorParams

    s = SensorParams()
    changes: dict[str, Any] = {"bridge_sign": (float(args.bridge_sign),) * 3,
                               "status_lead_s": args.status_lead_ms * 1e-3}
    if args.accel_noise is not None:
        changes["accel_noise_m_per_s2"] = args.accel_noise
    return dataclasses.replace(s, **changes)


def _write_truth(path: Path, truth: dict[str, Any], force: bool) -> None:
    from daq.outputs import open_exclusive

    with open_exclusive(path, force=force, what="truth file") as fh:
        fh.write((json.dumps(truth, indent=2) + "\n").encode())
    print(f"wrote the hidden truth to {path}", file=sys.stderr)


def plan_cache_dir() -> Path:
    """Where computed emulator plans are kept: $XDG_CACHE_HOME/rigtwin/emulator."""
    import os

    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rigtwin" / "emulator"
