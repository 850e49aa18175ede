"""``rigtwin demo``: the main job on a machine with no rig and no CAN kernel.

The rig emulator puts a mass-release test on python-can's virtual bus, the recorder captures it
with the release trigger armed, and the recording is replayed against the twin exactly as
``rigtwin replay REC --rrd --report`` does: the masses and load arm come from the rig's status
message, the gauges are calibrated from the load step, and the dashboard, report and summary
are written beside the recording.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from daq.errors import DaqError
from rigtwin.commands._common import (
    MAX_EMULATED_PHASE_S,
    add_layout_argument,
    add_rig_argument,
    float_in,
    rig_trigger_fields,
    run_reporting_errors,
    seed_int,
)
from rigtwin.commands._progress import add_quiet_argument

DEFAULT_OUT_DIR = Path("recordings")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin demo",
        description=(
            "Run an emulated mass-release test over a virtual CAN bus with the trigger armed, "
            "record it to recordings/demo-<time>.mcap, then replay it against the twin and write "
            "the Rerun dashboard (.rrd), the PNG report and the JSON summary beside it."
        ),
    )
    p.add_argument("--experiment", default="mass-release-2",
                   choices=("mass-release-1", "mass-release-2"),
                   help="emulated experiment (default: %(default)s)")
    add_layout_argument(p)
    p.add_argument("--seed", type=seed_int, default=7,
                   help="emulator seed (default: %(default)s)")
    p.add_argument("--pre", type=float_in(0.0, MAX_EMULATED_PHASE_S - 1.0), default=1.0,
                   metavar="S",
                   help="pre-trigger time kept, s (default: %(default)s)")
    p.add_argument("--post", type=float_in(0.0, MAX_EMULATED_PHASE_S - 0.5, lo_open=True),
                   default=4.0, metavar="S",
                   help="post-trigger time kept, s (default: %(default)s)")
    p.add_argument("-o", "--out-dir", type=Path, default=DEFAULT_OUT_DIR,
                   help="where the recording and results go, created if missing (default: "
                        "%(default)s, in the current directory)")
    add_quiet_argument(p)
    add_rig_argument(p)  # the whole job in the rig's DBC: emulated, recorded, replayed
    return p


def _record(args: argparse.Namespace, path: Path) -> dict[str, Any]:
    """Emulator and recorder on one virtual channel; returns recorder and emulator facts."""
    import can

    from daq.recorder import Recorder, TestMetadata, record_bus
    from daq.schema import DEFAULT_DBC
    from daq.trigger import TriggerConfig
    from emulator.rig import EmulatorConfig, RigEmulator
    from rigtwin.commands.emulate import plan_cache_dir, plan_with_progress

    channel = f"rigtwin-demo-{os.getpid()}"
    # realtime: a SCHED_FIFO sender where permitted, so the emulated nodes keep their rate
    # while the recorder shares the interpreter; the plan cache skips re-simulating a seed.
    config = EmulatorConfig(experiment=args.experiment, seed=args.seed,
                            pre_s=args.pre + 1.0, post_s=args.post + 0.5, realtime=True,
                            cache_dir=plan_cache_dir())
    rig = None
    if args.rig is not None:
        from twin.analysis.rigfile import load_rig  # lazy: only with --rig

        rig = load_rig(args.rig)
    names = rig_trigger_fields(rig, 50.0)
    if rig is not None and "accel_message" not in names and "status_message" not in names:
        raise DaqError(f"{args.rig}: the demo triggers on the release: the rig file maps "
                       "neither magnet nor bar-accelerometer signals")
    trigger = TriggerConfig(source="any", pre_s=args.pre, post_s=args.post, max_triggers=1,
                            **names)
    meta = TestMetadata(test_id=config.test_id, experiment=args.experiment,
                        operator="rigtwin demo", notes=f"emulator seed {args.seed}")
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as rx_bus, \
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                    preserve_timestamps=True) as tx_bus:
        recorder = Recorder(path, metadata=meta, trigger=trigger, channel=channel,
                            dbc=rig.dbc_path if rig is not None else DEFAULT_DBC,
                            sample_rates_hz=rig.sample_rates_hz if rig is not None else None,
                            layout=args.layout,
                            config={"emulator": {"experiment": args.experiment,
                                                 "seed": args.seed}})
        tx: Any = tx_bus
        if rig is not None:
            from twin.analysis.rigframes import TranslatingBus  # lazy: only with --rig

            tx = TranslatingBus(tx_bus, rig)
        with RigEmulator(tx, config) as emulator:
            n_frames = plan_with_progress(emulator, args.quiet)  # before the clock starts
            print(f"emulating {args.experiment} (seed {args.seed}) on virtual bus {channel!r}: "
                  f"{n_frames} frames over "
                  f"{config.pre_s + config.post_s:.1f} s ...", flush=True)
            stop = threading.Event()
            gc.freeze()  # the plan's objects need no collecting; keeps GC pauses short
            emulator.start()
            watchdog = threading.Timer(config.pre_s + config.post_s + 10.0, stop.set)
            watchdog.start()
            try:
                summary = record_bus(rx_bus, recorder, stop=stop, handle_signals=True)
            finally:
                watchdog.cancel()
                emulator.close()
            report = emulator.wait(timeout=5.0)
    if not summary.trigger_times_ns:
        raise DaqError(f"{path}: the release trigger never fired")
    print(summary.format())
    return {
        "frames": summary.frames,
        "dropped": summary.dropped,
        "trigger_t_ns": summary.trigger_times_ns[0],
        "release_t_ns": report.release_t_ns,
        "paths": [str(p) for p in summary.paths],
    }


def _replay(path: Path, rig: Path | None = None) -> dict[str, Path]:
    """Replay the recording against the twin like ``rigtwin replay REC --rrd --report``."""
    from rigtwin.commands.replay import replay_and_print
    from twin.views.replay_files import ReplayRequest

    print()
    return replay_and_print(ReplayRequest(path, rrd=True, report=True, rig=rig))


def _fresh_path(out_dir: Path, stamp: str) -> Path:
    """``demo-<stamp>.mcap`` (``-2``, ``-3``... within one second) whose recording and
    replay outputs are all free and can be created: checked before the emulator starts."""
    from daq.outputs import check_output

    for k in range(1, 1000):
        stem = f"demo-{stamp}" + (f"-{k}" if k > 1 else "")
        names = [f"{stem}{suffix}" for suffix in _OUTPUT_SUFFIXES]
        if not any((out_dir / n).exists() or (out_dir / n).is_symlink() for n in names):
            for n in names:
                check_output(out_dir / n, what="demo output")
            return out_dir / names[0]
    raise DaqError(f"{out_dir}: no free demo-{stamp}-N.mcap name")


#: what a demo writes: the recording, then the replay's outputs beside it
_OUTPUT_SUFFIXES = (".mcap", ".summary.json", ".rrd", ".report.png")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("demo", lambda: _run(args), also=(OSError,))


def _run(args: argparse.Namespace) -> int:
    try:
        args.out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DaqError(f"{args.out_dir}: cannot create the output directory: "
                       f"{exc.strerror}") from exc
    path = _fresh_path(args.out_dir, time.strftime("%Y%m%d-%H%M%S"))
    rec = _record(args, path)
    written = _replay(path, args.rig)
    summary_path = written["summary"]
    summary = json.loads(summary_path.read_text())
    summary["recorder"] = rec
    summary["emulator"] = {"experiment": args.experiment, "seed": args.seed}
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    rrd = written["rrd"]
    print()
    print(f"recording:  {path}   (inspect: rigtwin info {path})")
    print(f"dashboard:  {rrd}")
    print(f"report:     {written['report']}")
    print(f"summary:    {summary_path}")
    print()
    print("open the dashboard:")
    print(f"  rerun {rrd}                       (native viewer, where a display exists)")
    print(f"  rigtwin view {rrd} --web           (web viewer on http://127.0.0.1, no display)")
    return 0
