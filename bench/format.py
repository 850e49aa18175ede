"""Recording format: file size and read time, format 1 (JSON) vs 2 (protobuf) vs BLF.

A generated frame stream at the full rig rate (STRAIN and ACCEL at 2 kHz, RIG_STATUS at 50 Hz:
4,050 frames/s, noisy damped oscillations quantised to the DBC scale, counters running) is
written through :class:`daq.recorder.Recorder` (no real time: timestamps come from the stream)
in each format, and the same frames through python-can's ``BLFWriter``. Then each file is
read: raw frames (``McapSource.frames`` / ``can.BLFReader``), decoded samples
(``McapSource.samples``, a Python object per sample) and, for format 2, the vectorised
``McapSource.signal_table`` (numpy arrays per message).

    python bench/format.py               # 60 s of recording
    python bench/format.py --seconds 10  # shorter
    python bench/format.py --profile     # + where the time of a samples() read goes

Figures are CPU seconds of this process (``time.process_time``), one core.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import math
import pstats
import random
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import can
import cantools

from daq.mcapinfo import read_info
from daq.mcapio import McapSource
from daq.recorder import Recorder
from daq.schema import DEFAULT_DBC

T0_NS = 1_800_000_000_000_000_000


def rig_stream(seconds: float, seed: int = 1) -> Iterator[can.Message]:
    """Rig traffic in time order; the timestamp is the exact wire time."""
    db = cantools.database.load_file(str(DEFAULT_DBC))
    strain, accel = db.get_message_by_name("STRAIN"), db.get_message_by_name("ACCEL")
    status = db.get_message_by_name("RIG_STATUS")
    rng = random.Random(seed)
    n = round(seconds * 2000)
    for i in range(n):
        t = i / 2000
        ring = math.exp(-(t % 5)) * math.sin(2 * math.pi * 11 * t)
        t_ns = T0_NS + i * 500_000
        sv = {"output_shaft_mV": 4 + 3 * ring + rng.gauss(0, 0.01),
              "axle_left_mV": 6 + 2 * ring + rng.gauss(0, 0.01),
              "axle_right_mV": 5 - 2 * ring + rng.gauss(0, 0.01), "counter": i % 256,
              "overload_output_shaft": 0, "overload_axle_left": 0, "overload_axle_right": 0}
        av = {"bar_left_m_per_s2": 40 * ring + rng.gauss(0, 2),
              "bar_right_m_per_s2": -40 * ring + rng.gauss(0, 2),
              "pinion_tangential_m_per_s2": 25 * ring + rng.gauss(0, 2), "counter": i % 256,
              "clipped_bar_left": 0, "clipped_bar_right": 0, "clipped_pinion": 0}
        yield can.Message(timestamp=t_ns / 1e9, arbitration_id=strain.frame_id,
                          data=strain.encode(sv), is_extended_id=False, channel="can0")
        yield can.Message(timestamp=(t_ns + 120_000) / 1e9, arbitration_id=accel.frame_id,
                          data=accel.encode(av), is_extended_id=False, channel="can0")
        if i % 40 == 0:
            st = {"magnet_left": 1, "magnet_right": 1, "test_state": 2, "mass_left_kg": 10.0,
                  "mass_right_kg": 10.0, "test_id": 7, "counter": (i // 40) % 256,
                  "arm_length_m": 0.5}
            yield can.Message(timestamp=(t_ns + 240_000) / 1e9, arbitration_id=status.frame_id,
                              data=status.encode(st), is_extended_id=False, channel="can0")


def _cpu(fn: object) -> tuple[float, object]:
    t0 = time.process_time()
    out = fn()  # type: ignore[operator]
    return time.process_time() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="recording length")
    ap.add_argument("--profile", action="store_true", help="profile one samples() read")
    args = ap.parse_args()
    frames = list(rig_stream(args.seconds))
    n = len(frames)
    print(f"{n} frames, {args.seconds:g} s at {n / args.seconds:.0f} frames/s\n")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        files: dict[str, Path] = {}
        write_us: dict[str, float] = {}
        for v in (1, 2):
            p = files[f"MCAP v{v}"] = d / f"v{v}.mcap"
            rates = {"STRAIN": 2000.0, "ACCEL": 2000.0, "RIG_STATUS": 50.0}
            with Recorder(p, format_version=v, fsync=False, sample_rates_hz=rates) as rec:
                t0 = time.process_time()
                for m in frames:
                    rec.on_frame(m)
                write_us[f"MCAP v{v}"] = (time.process_time() - t0) / n * 1e6
        p = files["BLF"] = d / "same.blf"
        t0 = time.process_time()
        with can.BLFWriter(str(p)) as w:
            for m in frames:
                w.on_message_received(m)
        write_us["BLF"] = (time.process_time() - t0) / n * 1e6
        blf = p.stat().st_size
        print(f"{'format':<9} {'MB':>7} {'x BLF':>6} {'write µs/frame':>15} "
              f"{'frames s':>9} {'samples s':>10} {'columns s':>10} {'M samples/s':>12} "
              f"{'info s':>7}")
        for name, p in files.items():
            size = p.stat().st_size
            if name == "BLF":
                fr, _ = _cpu(lambda p=p: sum(1 for _ in can.BLFReader(str(p))))
                print(f"{name:<9} {size / 1e6:7.2f} {size / blf:6.2f} {write_us[name]:15.1f} "
                      f"{fr:9.2f} {'-':>10} {'-':>10} {'-':>12} {'-':>7}")
                continue
            with McapSource(p) as src:
                fr, _ = _cpu(lambda src=src: sum(1 for _ in src.frames()))
                sa, count = _cpu(lambda src=src: sum(len(s.values) for s in src.samples()))
                co, vals = _cpu(lambda src=src: sum(
                    v[2].size for v in src.signal_table().values()))
            info_s, _ = _cpu(lambda p=p: read_info(p))
            rate = float(vals) / co / 1e6  # type: ignore[arg-type]
            print(f"{name:<9} {size / 1e6:7.2f} {size / blf:6.2f} {write_us[name]:15.1f} "
                  f"{fr:9.2f} {sa:10.2f} {co:10.2f} {rate:12.2f} {info_s:7.2f}")
        print(f"\n(samples: {count} signal values in all; 'columns' = McapSource.signal_table"
              "(), numpy arrays of every message, whose values/s are the M samples/s; v1 goes "
              "through samples())")
        if args.profile:
            prof = cProfile.Profile()
            with McapSource(files["MCAP v2"]) as src:
                prof.enable()
                for _ in src.samples():
                    pass
                prof.disable()
            out = io.StringIO()
            pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
            print("\nprofile of McapSource.samples() on format 2 (by own time):")
            print("\n".join(out.getvalue().splitlines()[:40]))


if __name__ == "__main__":
    main()
