"""Recorder throughput on python-can's virtual bus: sustained frames/s, loss, CPU used.

A sender thread puts rig frames (STRAIN, ACCEL with their counters, RIG_STATUS at 50 Hz) on a
``virtual`` bus at a fixed total rate, paced in 1 ms batches; the recorder runs
:func:`daq.recorder.record_bus` in the main thread, raw + decoded + written to MCAP. Loss is
``sent - recorded`` plus counter gaps found by the codec; a rate is *sustained* when both are 0
and the recorder's backlog at the end of sending is under 0.25 s of frames (an 8 MiB
socketcan receive buffer holds about 2 s of the rig's traffic).

CPU is reported two ways: the recorder thread alone (``time.thread_time`` around the loop) and
the whole process (``time.process_time`` / wall, sender included; both share one GIL).

    python bench/daq_throughput.py                 # 9,000 frames/s for 60 s + max-rate search
    python bench/daq_throughput.py --seconds 5     # shorter run
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import cantools

from daq.codec import Codec
from daq.proto.wire import RawEncoder
from daq.recorder import Recorder, raw_frame_json, record_bus
from daq.schema import DEFAULT_DBC

FULL_BUS_FPS = 9000  # 8-byte standard frames at 1 Mbit/s: 111 bits unstuffed -> 9,009 frames/s


@dataclass
class Result:
    rate_fps: float
    seconds: float
    sent: int
    recorded: int
    codec_dropped: int
    backlog_frames: int
    recorder_cpu: float
    process_cpu: float
    file_mb: float

    @property
    def lost(self) -> int:
        return self.sent - self.recorded + self.codec_dropped

    @property
    def capacity_fps(self) -> float:
        """Frames/s one full core would record at this cost per frame."""
        return self.recorded / self.seconds / self.recorder_cpu if self.recorder_cpu else 0.0

    @property
    def sustained(self) -> bool:
        return self.lost == 0 and self.backlog_frames <= 0.25 * self.rate_fps


def _frames(db: cantools.database.can.Database, n: int) -> list[can.Message]:
    """n frames of the rig mix: strain/accel alternating, a status frame every 2 % of them."""
    st, ac, rs = (db.get_message_by_name(x) for x in ("STRAIN", "ACCEL", "RIG_STATUS"))
    out: list[can.Message] = []
    ci = {"STRAIN": 0, "ACCEL": 0, "RIG_STATUS": 0}
    for i in range(n):
        if i % 180 == 179:
            m, vals = rs, {"magnet_left": 1, "magnet_right": 1, "test_state": 2,
                           "mass_left_kg": 10.0, "mass_right_kg": 10.0, "test_id": 7,
                           "arm_length_m": 0.5}
        elif i % 2:
            m, vals = st, {"output_shaft_mV": (i % 997) * 0.01 - 5, "axle_left_mV": 1.0,
                           "axle_right_mV": -1.0, "overload_output_shaft": 0,
                           "overload_axle_left": 0, "overload_axle_right": 0}
        else:
            m, vals = ac, {"bar_left_m_per_s2": (i % 991) * 0.5 - 200, "bar_right_m_per_s2": 3.0,
                           "pinion_tangential_m_per_s2": -2.0, "clipped_bar_left": 0,
                           "clipped_bar_right": 0, "clipped_pinion": 0}
        vals["counter"] = ci[m.name] % 256
        ci[m.name] += 1
        out.append(can.Message(arbitration_id=m.frame_id, data=m.encode(vals),
                               is_extended_id=False))
    return out


def run(rate_fps: float, seconds: float, workdir: Path) -> Result:
    db = cantools.database.load_file(str(DEFAULT_DBC))
    # counters advance per message; the codec's node rates must match the sender's pacing
    share = {"STRAIN": 89 / 180, "ACCEL": 90 / 180, "RIG_STATUS": 1 / 180}
    rates = {k: rate_fps * v for k, v in share.items()}
    pattern = _frames(db, 180 * 256)
    channel = f"bench-{rate_fps:.0f}-{time.monotonic_ns()}"
    rx = can.Bus(interface="virtual", channel=channel)
    # the sender stamps each frame with its scheduled time, like a punctual node seen through
    # kernel receive timestamps: a stall of this thread (GIL, a loaded machine) then shows up
    # as a backlog for the recorder, as it would on a real bus, not as a node that paused
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    total = round(rate_fps * seconds)
    stop = threading.Event()
    sent = [0]
    done_at = [0.0]

    def sender() -> None:
        t0 = time.perf_counter()
        wall0 = time.time()
        batch = max(1, round(rate_fps / 1000))
        i = 0
        while i < total:
            for _ in range(min(batch, total - i)):
                msg = pattern[i % len(pattern)]
                msg.timestamp = wall0 + i / rate_fps
                tx.send(msg)
                i += 1
            sent[0] = i
            delay = t0 + i / rate_fps - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        done_at[0] = time.perf_counter()

    path = workdir / f"bench-{rate_fps:.0f}.mcap"
    rec = Recorder(path, sample_rates_hz=rates, channel="virtual")
    th = threading.Thread(target=sender, daemon=True)
    backlog = [0]

    def watch() -> None:
        th.join()
        backlog[0] = sent[0] - rec.frames
        # let the recorder drain, then stop it
        deadline = time.monotonic() + 5.0
        while rec.frames < sent[0] and time.monotonic() < deadline:
            time.sleep(0.01)
        stop.set()

    wall0, cpu0 = time.perf_counter(), time.process_time()
    th.start()
    threading.Thread(target=watch, daemon=True).start()
    tcpu0 = time.thread_time()
    summary = record_bus(rx, rec, stop=stop, handle_signals=False, poll_s=0.01)
    tcpu = time.thread_time() - tcpu0
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    rx.shutdown()
    tx.shutdown()
    res = Result(
        rate_fps=rate_fps, seconds=seconds, sent=sent[0], recorded=summary.frames_written,
        codec_dropped=summary.dropped_total, backlog_frames=backlog[0],
        recorder_cpu=tcpu / wall, process_cpu=cpu / wall,
        file_mb=summary.file_size_bytes / 1e6,
    )
    path.unlink(missing_ok=True)
    return res


def per_frame_costs(n: int = 20000) -> list[tuple[str, float]]:
    """CPU µs per frame of the hot path's parts, measured on the same rig frame mix."""
    db = cantools.database.load_file(str(DEFAULT_DBC))
    frames = _frames(db, n)
    t0 = 1_700_000_000.0
    for i, m in enumerate(frames):
        m.timestamp = t0 + i / FULL_BUS_FPS
        m.channel = "vcan0"
    by_id = {m.frame_id: m for m in db.messages}
    out: list[tuple[str, float]] = []

    def clock(label: str, fn: Callable[[], None]) -> None:
        c0 = time.process_time()
        fn()
        out.append((label, (time.process_time() - c0) / n * 1e6))

    def cantools_only() -> None:
        for m in frames:
            by_id[m.arbitration_id].decode(m.data, decode_choices=False)

    rates = {"STRAIN": FULL_BUS_FPS * 89 / 180, "ACCEL": FULL_BUS_FPS * 90 / 180,
             "RIG_STATUS": FULL_BUS_FPS / 180}
    codec = Codec(sample_rates_hz=rates)

    def codec_only() -> None:
        for m in frames:
            codec.decode(m.arbitration_id, bytes(m.data), int(m.timestamp * 1e9))

    def raw_json() -> None:
        for m in frames:
            raw_frame_json(m, int(m.timestamp * 1e9), "vcan0")

    raw_pb = RawEncoder().encode

    def raw_proto() -> None:
        for m in frames:
            raw_pb(m, int(m.timestamp * 1e9), "vcan0")

    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(Path(tmp) / "cost.mcap", sample_rates_hz=rates)

        def full() -> None:
            for m in frames:
                rec.on_frame(m)

        clock("cantools Message.decode", cantools_only)
        clock("codec.decode (cantools + counters + timing)", codec_only)
        clock("raw frame JSON (format 1)", raw_json)
        clock("raw frame protobuf (format 2, what is written)", raw_proto)
        clock("Recorder.on_frame (decode + 2 encodings + 2 MCAP writes)", full)
        rec.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="duration of the main run")
    ap.add_argument("--rate", type=float, default=FULL_BUS_FPS, help="main-run frames/s")
    ap.add_argument("--search-seconds", type=float, default=3.0,
                    help="duration of each max-rate step")
    ap.add_argument("--no-search", action="store_true", help="skip the max-rate search")
    args = ap.parse_args()
    rows: list[Result] = []
    costs = per_frame_costs()
    with tempfile.TemporaryDirectory() as tmp:
        rows.append(run(args.rate, args.seconds, Path(tmp)))
        if not args.no_search:
            rate = 12000.0
            while rate <= 80000:
                r = run(rate, args.search_seconds, Path(tmp))
                rows.append(r)
                if not r.sustained:
                    break
                rate *= 1.33
    hdr = (f"{'frames/s':>9} {'s':>5} {'sent':>8} {'recorded':>9} {'lost':>5} {'backlog':>8} "
           f"{'recorder CPU':>13} {'process CPU':>12} {'capacity/core':>14} {'MB':>7}  sustained")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r.rate_fps:9.0f} {r.seconds:5.0f} {r.sent:8d} {r.recorded:9d} {r.lost:5d} "
              f"{r.backlog_frames:8d} {100 * r.recorder_cpu:12.1f}% {100 * r.process_cpu:11.1f}% "
              f"{r.capacity_fps:14.0f} {r.file_mb:7.2f}  {'yes' if r.sustained else 'NO'}")
    print()
    total = costs[-1][1]
    print(f"{'per-frame CPU cost':<56} {'µs':>6} {'share':>6}")
    for label, us in costs:
        print(f"{label:<56} {us:6.2f} {us / total:6.0%}")
    print(f"{'=> one core at ' + str(FULL_BUS_FPS) + ' frames/s (no bus receive)':<56} "
          f"{total * FULL_BUS_FPS / 1e4:5.1f}%")
    main_row = rows[0]
    ok = [r.rate_fps for r in rows if r.sustained]
    print()
    print(f"at {main_row.rate_fps:.0f} frames/s: recorder thread "
          f"{100 * main_row.recorder_cpu:.1f}% of one core (target <= 35%), "
          f"lost {main_row.lost}")
    if len(rows) > 1:
        print(f"max sustained rate found: {max(ok) if ok else 0:.0f} frames/s "
              "(virtual bus; sender shares the GIL)")


if __name__ == "__main__":
    main()
