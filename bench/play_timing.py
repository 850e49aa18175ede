"""Timing of ``rigtwin play`` on python-can's virtual bus: each frame's error against its schedule.

The tests check that playback is complete, in order and never early; how close to the schedule
the frames leave depends on the machine and its load, so the figures live here. One emulated
mass-release test (4.05 s, 16,400 frames) is recorded without a bus (timestamps fed in), then
played with the default scheduler and from a SCHED_FIFO thread (where permitted), at rate 1 and 2.

    python bench/play_timing.py            # every configuration once
    python bench/play_timing.py --repeat 3
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import can

from daq.play import PlayConfig, PlayReport, play
from daq.recorder import Recorder, TestMetadata
from emulator.rig import EmulatorConfig, RigEmulator

T0 = 1_700_000_000.0


def make_recording(path: Path) -> None:
    emu = RigEmulator(None, EmulatorConfig("mass-release-2", seed=2, pre_s=1.0, post_s=3.0))
    with Recorder(path, metadata=TestMetadata(test_id=1, experiment="mass-release-2")) as rec:
        for f in emu.schedule:
            rec.on_frame(can.Message(timestamp=T0 + f.t_s, arbitration_id=f.arbitration_id,
                                     data=f.data, is_extended_id=False, channel="vcan0"))


def play_once(path: Path, config: PlayConfig) -> PlayReport:
    chan = f"bench-play-{time.perf_counter_ns()}"
    tx = can.Bus(interface="virtual", channel=chan)
    rx = can.Bus(interface="virtual", channel=chan, receive_own_messages=False)
    try:
        report = play(path, tx, config)
        n = 0
        while rx.recv(0) is not None:
            n += 1
        if n != report.frames_sent:
            raise SystemExit(f"receiver got {n} of {report.frames_sent} frames")
        return report
    finally:
        tx.shutdown()
        rx.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "test.mcap"
        make_recording(path)
        rows = []
        for realtime in (False, True):
            for rate in (1.0, 2.0):
                for _ in range(args.repeat):
                    r = play_once(path, PlayConfig(rate=rate, realtime=realtime))
                    rows.append((realtime and r.realtime, rate, r))
    print(f"{'scheduler':<12} {'rate':>4} {'frames':>7} {'wall s':>7} {'p50 µs':>8} "
          f"{'p99 µs':>8} {'max µs':>8} {'>1 ms':>6}")
    for rt, rate, r in rows:
        print(f"{'SCHED_FIFO' if rt else 'default':<12} {rate:>4g} {r.frames_sent:>7} "
              f"{r.wall_s:>7.3f} {r.timing_error_p50_s * 1e6:>8.1f} "
              f"{r.timing_error_p99_s * 1e6:>8.1f} {r.timing_error_max_s * 1e6:>8.0f} "
              f"{r.late_over_1ms:>6}")


if __name__ == "__main__":
    main()
