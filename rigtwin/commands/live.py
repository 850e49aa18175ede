"""``rigtwin live``: record a test and run the twin and the dashboard alongside, as it happens.

The DAQ recorder receives the bus (main thread) and writes the MCAP file with the release trigger
armed; every decoded sample and event is also handed to the twin (a listener), which runs in a
child process (:class:`twin.live.process.OnlineProcess`; batches every --step-interval, at
SCHED_FIFO where permitted) or on a thread of this one (:class:`twin.live.worker.
OnlineWorker`): it waits for the release, starts the model from the load the rig reports, and
logs each measured STRAIN sample with its simulated partner to the dashboard
(:class:`twin.views.dashboard.LiveDashboard` fed by :class:`twin.live.feed.DashboardFeed`, only
when --rrd or --web is given; twist and gaps every --dashboard-interval, raw mV and
accelerometers every 0.1 s). At the end the lag from a frame's receive time to its simulated
sample being sent to the Rerun stream is reported (p50/p99), with the CPU time of the receive and
twin threads.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigtwin.commands._common import (
    add_rig_argument,
    chunk_seconds,
    float_in,
    int_in,
    positive_int,
    rig_trigger_fields,
    run_reporting_errors,
    trigger_post_seconds,
    trigger_pre_seconds,
    wall_seconds,
)
from rigtwin.commands.record import ROCKING_PRE_S

if TYPE_CHECKING:
    from twin.analysis.rigfile import RigDescription
    from twin.live.feed import DashboardFeed

EPILOG = """\
examples:
  rigtwin live -i socketcan -c vcan0 --rrd live.rrd            drop the masses; Ctrl-C stops
  rigtwin live -i socketcan -c can0 -b 1000000 --web -o test.mcap --post 5
  rigtwin live -c vcan0 --rrd x.rrd --sample-rate STRAIN=100 --sample-rate ACCEL=100 \\
      --sample-rate RIG_STATUS=2.5 --max-triggers 1              an emulator at --rate-scale 0.05

The recording is a triggered one (as 'rigtwin record --trigger any --mode single'): --pre s
before and --post s after the release go to OUT.mcap (default recordings/live-<time>.mcap).
The twin simulates every STRAIN sample from the release on for --post s. With node rates slowed
down (--sample-rate, e.g. an emulator at a reduced --rate-scale) the twin runs its model time
slower by the same factor (STRAIN rate / DBC rate), or as --time-scale says.
"""


def build_parser() -> argparse.ArgumentParser:
    from daq.bus import add_bus_arguments
    from daq.outputs import add_force_argument

    p = argparse.ArgumentParser(
        prog="rigtwin live",
        description="Record CAN traffic with the release trigger armed and run the twin and the "
                    "dashboard on the live samples: measured and simulated twist side by side.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bus_arguments(p)
    p.add_argument("-o", "--output", type=Path, default=None, metavar="OUT.mcap",
                   help="recording (default: recordings/live-<time>.mcap)")
    p.add_argument("--rrd", type=Path, default=None, metavar="FILE.rrd",
                   help="stream the dashboard to this Rerun file")
    add_force_argument(p, "outputs (recordings, --rrd, --sim-out, --summary-json)")
    p.add_argument("--web", action="store_true",
                   help="serve the Rerun web viewer on 127.0.0.1 (when no display is there)")
    p.add_argument("--duration", type=wall_seconds, default=None, metavar="S",
                   help="stop after S seconds (default: after --max-triggers, or Ctrl-C)")
    p.add_argument("--pre", type=trigger_pre_seconds, default=None, metavar="S",
                   help="pre-trigger time kept in the file (default: 1 s; with --experiment "
                        "rocking 6 test seconds, so the file holds the rocking and the rest "
                        "before it, as 'rigtwin replay' needs)")
    p.add_argument("--post", type=trigger_post_seconds, default=5.0, metavar="S",
                   help="post-trigger time kept and simulated (default: %(default)s s)")
    p.add_argument("--trigger", choices=("release", "accel", "any"), default="any",
                   help="what fires the recorder's trigger (default: %(default)s)")
    p.add_argument("--max-triggers", type=positive_int, default=None, metavar="N",
                   help="stop after N tests (default: keep re-arming)")
    p.add_argument("--sample-rate", action="append", default=[], metavar="MSG=HZ",
                   help="override a node's nominal sample rate (repeatable)")
    p.add_argument("--time-scale", type=float_in(1e-3, 1e3), default=None, metavar="X",
                   help="test seconds per recorded second (default: from --sample-rate STRAIN)")
    p.add_argument("--experiment", default="auto", metavar="NAME",
                   help="experiment whose load law starts the model: mass-release-1, "
                        "mass-release-2, rocking, or auto (default): rocking when RIG_STATUS "
                        "reports the rocking state before the release, else a mass release of "
                        "the reported masses. Rocking fits the hand torque on the history at "
                        "the hands-off and starts the model from the rocked state")
    p.add_argument("--backend", choices=("auto", "numba", "numpy"), default="auto",
                   help="exact solver loop: compiled when numba is there (auto), or numpy "
                        "(no compile step; for slow emulated machines) (default: %(default)s)")
    p.add_argument("--params", type=Path, default=None, metavar="FILE",
                   help="rig parameter file of the twin, e.g. from 'rigtwin identify' "
                        "(default: the shipped rig.toml)")
    p.add_argument("--sensor-map", type=Path, default=None, metavar="FILE",
                   help="sensor calibration (TOML/JSON; default: the nominal map)")
    p.add_argument("--step-interval", type=float_in(1e-4, 10.0), default=0.01, metavar="S",
                   help="how often samples go to the twin, which steps on each batch (default: "
                        "%(default)s s; with --twin-in thread 0.02 leaves the receive thread "
                        "more of the GIL)")
    p.add_argument("--dashboard-interval", type=float_in(1e-3, 10.0), default=0.02, metavar="S",
                   help="send the dashboard's queued twist and gap samples this often (default: "
                        "%(default)s s; a web viewer on a slow machine keeps up better with 0.1)")
    p.add_argument("--twin-in", choices=("process", "thread"), default="process",
                   help="run the twin and dashboard in a child process (own GIL; the default) "
                        "or in a thread of this one (no second interpreter to start)")
    p.add_argument("--no-realtime", action="store_true",
                   help="do not run the twin's child process at SCHED_FIFO priority (by default "
                        "it does where permitted: root, CAP_SYS_NICE or an rtprio limit)")
    p.add_argument("--sim-out", type=Path, default=None, metavar="FILE.npz",
                   help="also save the measured/simulated samples and per-sample lag here")
    p.add_argument("--summary-json", type=Path, default=None, metavar="FILE.json",
                   help="write the run's summary (tests, samples, lag, CPU) as JSON")
    p.add_argument("--chunk-interval", type=chunk_seconds, default=0.1, metavar="S",
                   help="close an MCAP chunk this often (default: %(default)s s; closing one "
                        "compresses it on the receive thread, and a 0.5 s chunk held the "
                        "twin's samples up ~10 ms)")
    p.add_argument("--rcvbuf", type=int_in(0, 2**31 - 1), default=8 * 1024 * 1024, metavar="BYTES",
                   help="socketcan receive buffer to request (default: %(default)s)")
    add_rig_argument(p)  # decode with the rig's DBC; the twin reads through its mapping
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("live", lambda: _run(args))


#: SCHED_FIFO priority of the twin's child process (below the emulator's sender, 10); the
#: receive thread at SCHED_FIFO too was measured: more CPU (GIL hand-offs with the sender), no
#: less lag
_TWIN_PRIORITY = 5


def _setup(opts: dict[str, Any]) -> tuple[Any, DashboardFeed, Any, Any]:
    """Twin, dashboard and consumer (in the twin's process: a child one or this one)."""
    from twin.live.feed import SLOW_S, DashboardFeed
    from twin.live.online import OnlineConfig, OnlineTwin
    from twin.powertrain.models import get_model
    from twin.solvers.exact.solver import ExactSolver

    sensor_map = None
    if opts["sensor_map"] is not None:
        from twin.analysis.calibration import load_sensor_map

        sensor_map = load_sensor_map(opts["sensor_map"])
    system = get_model("rig", opts.get("params"))
    twin = OnlineTwin(system, config=OnlineConfig(**opts["config"]), sensor_map=sensor_map,
                      solver=ExactSolver(system, backend=opts["backend"]))
    dashboard: Any = None
    if opts["rrd"] is not None or opts["web"]:
        from twin.views.dashboard import LiveDashboard

        # flushed by the consumer (every --dashboard-interval), never on its own
        dashboard = LiveDashboard(rrd_path=opts["rrd"], web=opts["web"],
                                  flush_interval_s=1e9)
        dashboard.set_lash({c.name: c.lash_m for c in system.clearances})
        if dashboard.url and not opts["quiet"]:
            print(f"dashboard: {dashboard.url}", file=sys.stderr, flush=True)
    consumer = DashboardFeed(dashboard, keep=opts["keep"], send_s=opts["send_s"], slow_s=SLOW_S,
                         slack_s=opts["slack_s"])
    return twin, consumer, consumer.on_close, consumer.finish


def _short_rocking_records(tests: Any, pre_s: float, scale: float) -> list[str]:
    """Warnings for rocking tests whose file does not hold the rocking (replay needs it)."""
    out = []
    for t in tests:
        fit = getattr(t, "rocking", None)
        if not fit:
            continue
        need_s = (-float(fit["hands_on_t_s"]) + 0.1) / scale  # recorded seconds
        if pre_s < need_s:
            out.append(f"rocking test released at {t.t_ns} ns: the recording keeps {pre_s:g} s "
                       f"before the hands-off but the hands went on {need_s:.1f} s before it; "
                       "'rigtwin replay' needs all of it (use --experiment rocking, whose "
                       "default --pre is 6 s, or a longer --pre)")
    return out


def _listener(put: Callable[[Any], None], rig: RigDescription | None) -> Callable[[Any], None]:
    """The twin's feed; with a rig file, its samples mapped into the canonical layout first."""
    if rig is None or rig.is_canonical:
        return put
    from daq.codec import DecodedSample
    from twin.analysis.rigframes import SampleMapper  # lazy: only with --rig

    mapper = SampleMapper(rig)

    def feed(item: Any) -> None:
        if isinstance(item, DecodedSample):
            for s in mapper.map(item):
                put(s)
        else:
            put(item)

    return feed


def _time_scale(args: argparse.Namespace, rates: dict[str, float], codec_rate: float | None,
                strain_msg: str = "STRAIN") -> float:
    from daq.errors import ConfigError

    if args.time_scale is not None:
        if not args.time_scale > 0:
            raise ConfigError(f"--time-scale must be > 0, got {args.time_scale}")
        return float(args.time_scale)
    if strain_msg in rates and codec_rate:
        return rates[strain_msg] / codec_rate
    return 1.0


def _run(args: argparse.Namespace) -> int:
    import functools

    from daq.bus import RigBus, bus_config_from_args
    from daq.codec import Codec, parse_sample_rates
    from daq.errors import ConfigError
    from daq.outputs import check_output
    from daq.recorder import Recorder, TestMetadata, print_progress, record_bus
    from daq.schema import DEFAULT_DBC
    from daq.trigger import TriggerConfig
    from twin.live.feed import rocking_text, twin_side_results
    from twin.live.process import OnlineProcess
    from twin.live.worker import OnlineWorker

    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration must be > 0 s, got {args.duration}")
    if not 0 < args.chunk_interval <= 1.0:
        raise ConfigError(f"--chunk-interval must be in (0, 1] s, got {args.chunk_interval}")
    if not 0 < args.step_interval <= 1.0:
        raise ConfigError(f"--step-interval must be in (0, 1] s, got {args.step_interval}")
    if not 0 <= args.dashboard_interval <= 1.0:
        raise ConfigError(f"--dashboard-interval must be in [0, 1] s, got "
                          f"{args.dashboard_interval}")
    rates = parse_sample_rates(args.sample_rate)
    rig = None
    strain_msg = "STRAIN"
    if args.rig is not None:
        from twin.analysis.rigfile import load_rig  # lazy: only with --rig

        rig = load_rig(args.rig)
        strain_msg = rig.signals["axle_left"].message
        rates = {**rig.sample_rates_hz, **rates}
    codec = Codec(rig.dbc_path if rig is not None else DEFAULT_DBC, sample_rates_hz=None)
    scale = _time_scale(args, rates, codec.messages[strain_msg].sample_rate_hz or
                        (rig.sample_rates_hz.get(strain_msg) if rig is not None else None),
                        strain_msg)
    pre = args.pre if args.pre is not None else (
        ROCKING_PRE_S / scale if args.experiment == "rocking" else 1.0)
    trigger = TriggerConfig(source=args.trigger, pre_s=pre, post_s=args.post,
                            mode="single", max_triggers=args.max_triggers,
                            **rig_trigger_fields(rig, 50.0))
    opts = {"config": {"experiment": args.experiment, "time_scale": scale,
                       "duration_s": args.post * scale + 0.03},
            "sensor_map": args.sensor_map, "params": args.params, "backend": args.backend,
            "rrd": args.rrd,
            "web": args.web, "quiet": args.quiet, "keep": args.sim_out is not None,
            "send_s": args.dashboard_interval, "slack_s": args.step_interval / 2}
    out = args.output
    if out is None:
        out = Path("recordings") / f"live-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{out.parent}: cannot create the recordings directory: "
                              f"{exc.strerror}") from exc
    # every output, before the twin starts and the trigger is armed (the recorder checks its
    # own names again, with the OUT-NNN pattern of later triggers)
    for path, what in ((out, "recording"), (args.rrd, "--rrd"), (args.sim_out, "--sim-out"),
                       (args.summary_json, "--summary-json")):
        if path is not None:
            check_output(path, force=args.force, what=what)
    twin_side: Any
    if args.twin_in == "process":
        twin_side = OnlineProcess(functools.partial(_setup, opts),
                                  interval_s=args.step_interval,
                                  realtime_priority=0 if args.no_realtime else _TWIN_PRIORITY)
        twin_side.start()
        twin = consumer = None
    else:
        twin, consumer, on_close, _finish = _setup(opts)
        twin_side = OnlineWorker(twin, consumer, interval_s=args.step_interval,
                                 on_close=on_close)
    # In thread mode the twin thread drops the GIL inside every numpy/Rerun call and then waits
    # up to one switch interval (5 ms by default) to get it back from the busy receive thread;
    # with ~20 such calls per step that alone was ~100 ms of lag. 0.5 ms keeps it to a few ms.
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(min(old_switch, 0.0005))
    gc.freeze()  # what exists now is never garbage: full collections stay short
    cpu0, proc0, wall0 = time.thread_time(), time.process_time(), time.monotonic()
    try:
        with RigBus(bus_config_from_args(args), rcvbuf_bytes=args.rcvbuf or None) as bus:
            recorder = Recorder(out, trigger=trigger, sample_rates_hz=rates,
                                dbc=codec.dbc_path,
                                channel=bus.channel, listeners=[_listener(twin_side.put, rig)],
                                chunk_interval_s=args.chunk_interval,
                                metadata=TestMetadata(
                                    experiment="" if args.experiment == "auto"
                                    else args.experiment, operator="rigtwin live"),
                                config={"live": {"time_scale": scale,
                                                 "twin_in": args.twin_in}},
                                force=args.force)
            with recorder:
                twin_side.start()
                if not args.quiet:
                    print(f"live: {bus.channel_info} -> {out}, twin ({args.twin_in}) "
                          f"{'and dashboard ' if opts['rrd'] or opts['web'] else ''}armed; "
                          "Ctrl-C stops", file=sys.stderr)
                summary = record_bus(bus, recorder, duration_s=args.duration,
                                     progress=None if args.quiet else print_progress)
                rx_cpu = time.thread_time() - cpu0
            res = twin_side_results(twin_side, twin, consumer)
    finally:
        twin_side.close()
        if consumer is not None and consumer.dashboard is not None:
            consumer.dashboard.close()  # safe twice; here for an error on the way
        sys.setswitchinterval(old_switch)
        gc.unfreeze()
    from daq.outputs import claimed_output

    wall = time.monotonic() - wall0
    proc_cpu = time.process_time() - proc0 + res["child_cpu_s"]
    if not args.quiet and sys.stderr.isatty():
        sys.stderr.write("\n")
    lag, tests, counts = res["lag"], res["tests"], res["consumer"]
    report: dict[str, Any] = {
        "recording": [str(p) for p in summary.paths],
        "frames": summary.frames,
        "dropped": summary.dropped_total,
        "trigger_times_ns": list(summary.trigger_times_ns),
        "time_scale": scale,
        "twin_in": args.twin_in,
        "tests": [{"release_t_ns": t.t_ns, "candidate_t_ns": t.candidate_t_ns,
                   "source": t.source, "refined_by": t.refined_by,
                   "masses_kg": [t.mass_left_kg, t.mass_right_kg],
                   "arm_length_m": t.arm_length_m, "calibration": t.calibration,
                   "experiment": t.experiment, "rocking": t.rocking}
                  for t in tests],
        "measured_samples": counts["measured"],
        "simulated_samples": counts["simulated"],
        "simulated_impacts": counts["impacts"],
        "backfilled_samples": counts["backfilled"],
        "lag": lag.to_dict(),
        "cpu": {"wall_s": wall, "process_s": proc_cpu, "receive_thread_s": rx_cpu,
                "twin_thread_s": lag.worker_cpu_s, "twin_process_s": res["child_cpu_s"],
                "process_per_core": proc_cpu / wall / _cores() if wall > 0 else 0.0},
        "errors": res["errors"],
    }
    print(summary.format())
    for t in tests:
        print(f"twin: release at {t.t_ns} ns ({t.refined_by}, seen by {t.source}), masses "
              f"{t.mass_left_kg:.2f}/{t.mass_right_kg:.2f} kg, arm {t.arm_length_m:.3f} m"
              + rocking_text(t).replace("  \n", "; "))
    print(f"twin: {counts['simulated']} of {counts['measured']} STRAIN samples simulated, "
          f"{counts['impacts']} impacts"
          + (f"; {counts['backfilled']} rocking samples simulated back to the hands-on"
             if counts["backfilled"] else ""))
    print(lag.format())
    where = "twin process" if args.twin_in == "process" else "twin thread"
    print(f"cpu: {proc_cpu:.2f} s over {wall:.2f} s wall "
          f"({100 * report['cpu']['process_per_core']:.0f} % of {_cores()} cores, incl. the "
          f"{where}); receive thread {rx_cpu:.2f} s, twin thread {lag.worker_cpu_s:.2f} s")
    report["errors"] += _short_rocking_records(tests, pre, scale)
    for err in report["errors"]:
        print(f"rigtwin live: warning: {err}", file=sys.stderr)
    if args.sim_out is not None and counts["run"] is not None:
        with claimed_output(args.sim_out, force=args.force, what="--sim-out") as sim_out:
            _save_sim(sim_out, counts["run"], res["lag_ms"])
    if args.summary_json is not None:
        with claimed_output(args.summary_json, force=args.force, what="--summary-json") as js:
            js.write_text(json.dumps(report, indent=2, default=float) + "\n")
    return 0


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
        os.cpu_count() or 1)


def _save_sim(path: Path, run: Any, lag_ms: Any) -> None:
    import numpy as np

    arrays: dict[str, Any] = {
        "t_ns": run.t_ns, "rx_t_ns": run.rx_t_ns, "simulated": run.simulated,
        "lag_ms": lag_ms,
        "impact_t_ns": np.array([i.t_ns for i in run.impacts], dtype=np.int64),
    }
    for prefix, group in (("measured_rad_", run.measured_rad), ("measured_mv_", run.measured_mv),
                          ("simulated_rad_", run.simulated_rad), ("gap_m_", run.gaps_m)):
        arrays.update({prefix + k: v for k, v in group.items()})
    bf = run.backfill
    if bf is not None:  # rocking: the model's run through the hands-on phase
        arrays["backfill_t_ns"] = bf.t_ns
        for prefix, group in (("backfill_measured_rad_", bf.measured_rad),
                              ("backfill_simulated_rad_", bf.simulated_rad),
                              ("backfill_gap_m_", bf.gaps_m)):
            arrays.update({prefix + k: v for k, v in group.items()})
    np.savez_compressed(path, **arrays)
