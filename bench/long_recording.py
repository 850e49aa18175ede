"""Issue 11's long-recording figures, measured: ``rigtwin replay`` and ``rigtwin info`` of 60
minutes of continuous rig logging holding 120 mass-release tests.

The long file is made in minutes, not an hour: the emulator computes ONE test (mass-release-2,
10 s before and 20.72 s after the release, no real time), and its frames are fed to
:class:`daq.recorder.Recorder` ``on_frame`` again and again, each copy shifted by the tile length
and given its own test id in ``RIG_STATUS``. Everything downstream of the frames is the real
thing: the recorder decodes, counts and chunks every frame as it would on the bus.

Why 30.72 s: the sensor nodes stamp each frame with an 8-bit rolling counter, and 30.72 s holds
61,440 frames of each 2 kHz message and 1,536 of the 50 Hz status, both multiples of 256. The
copies therefore join with the counters running on (no drop, reset or time gap is recorded at
a seam) and the frame times keep their period across it. At a seam the rig goes from the
released state of one test to the loaded rest of the next: a step, like re-hanging the masses.

Then, each in a subprocess (imports and the numba kernel load included; bytecode caching on as
for an installed package, one warm-up run first): ``rigtwin replay`` of the whole file (one
summary per test), ``rigtwin info`` and ``rigtwin info --verify``; CPU seconds (the child's
rusage) and peak RSS (its VmHWM) side by side with the targets.

    python bench/long_recording.py                  # 120 tests = 61.4 min (~15 min in all)
    python bench/long_recording.py --tests 10       # shorter
    python bench/long_recording.py --keep /tmp/long.mcap   # keep (and reuse) the file
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cantools

from daq.bus import RxMessage
from daq.mcapinfo import read_info
from daq.recorder import Recorder
from daq.schema import DEFAULT_DBC
from emulator.config import EmulatorConfig
from emulator.rig import RigEmulator

sys.path.insert(0, str(Path(__file__).resolve().parent))
# the child runner and the epoch of the bench beside this one
from recording_format import REPO, T0_NS, timed_child

PRE_S = 10.0
TILE_S = 30.72  # whole counter wraps of every message (see the module doc)
RATES = {"STRAIN": 2000.0, "ACCEL": 2000.0, "RIG_STATUS": 50.0}


def tile(pre_s: float = PRE_S, tile_s: float = TILE_S) -> list[tuple[int, int, bytes]]:
    """One emulated test as (ns from the tile start, arbitration id, data), t in [0, tile)."""
    em = RigEmulator(None, EmulatorConfig(pre_s=pre_s, post_s=tile_s - pre_s))
    tile_ns = round(tile_s * 1e9)
    out = [(round((f.t_s + pre_s) * 1e9), f.arbitration_id, bytes(f.data)) for f in em.schedule]
    return [f for f in out if f[0] < tile_ns]


def write_long(path: Path, tests: int) -> tuple[int, int, float]:
    """``tests`` copies of the test through the Recorder; (tests, frames, CPU seconds)."""
    frames = tile()
    db = cantools.database.load_file(str(DEFAULT_DBC))
    assert isinstance(db, cantools.database.can.Database)
    status = db.get_message_by_name("RIG_STATUS")
    # the status frames decoded once; each copy re-encodes them with its own test id
    decoded = {i: dict(status.decode(data, decode_choices=False))  # type: ignore[arg-type]
               for i, (_t, aid, data) in enumerate(frames) if aid == status.frame_id}
    tile_ns = round(TILE_S * 1e9)
    n = 0
    t0 = time.process_time()
    with Recorder(path, fsync=False, sample_rates_hz=RATES,
                  extra_metadata={"bench": f"{tests} tiled mass-release-2 tests"}) as rec:
        for k in range(tests):
            base = T0_NS + k * tile_ns
            for i, (t, aid, data) in enumerate(frames):
                v: dict[str, Any] | None = decoded.get(i)
                if v is not None:
                    v["test_id"] = k + 1
                    data = bytes(status.encode(v))
                m = RxMessage(timestamp=(base + t) / 1e9, arbitration_id=aid, data=data,
                              is_extended_id=False, channel="can0")
                m.t_ns = base + t
                rec.on_frame(m)
                n += 1
    return tests, n, time.process_time() - t0


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as installed: the bytecode is cached
    return env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tests", type=int, default=120,
                    help=f"tests, one per {TILE_S} s (default 120: 61.4 min)")
    ap.add_argument("--keep", type=Path, default=None, metavar="FILE.mcap",
                    help="write the recording here and keep it; reused when it exists")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        rec = args.keep or d / "long.mcap"
        made = ""
        if rec.exists():
            made = "reused"
        else:
            tests, n, cpu = write_long(rec, max(1, args.tests))
            made = (f"{tests} tests, {n} frames through Recorder.on_frame in {cpu:.0f} s CPU "
                    f"({cpu / n * 1e6:.1f} µs/frame)")
        info = read_info(rec, verify=False)
        print(f"{rec}: {rec.stat().st_size / 1e6:.0f} MB, {info.chunk_count} chunks; {made}")
        env = _env()
        cli = [sys.executable, "-m", "rigtwin.cli"]
        timed_child([*cli, "info", str(rec)], env)  # warm-up: bytecode written
        icpu, irss, _o, icode = timed_child([*cli, "info", str(rec)], env)
        vcpu, vrss, _o, vcode = timed_child([*cli, "info", "--verify", str(rec)], env)
        out = d / "out"
        out.mkdir()
        rcpu, rrss, _o, rcode = timed_child(
            [*cli, "replay", str(rec), "--out-dir", str(out), "--force", "-q"], env)
        done = len(list(out.glob(f"{rec.stem}.*.summary.json")))
        minutes = info.duration_s / 60
        ok = {0: ""}
        rows = [
            ("what", "measured", "target"),
            (f"rigtwin replay, {minutes:.1f} min", f"{rcpu:.1f} s CPU, {rrss:.0f} MB peak, "
             f"{done} test summaries{ok.get(rcode, f' (exit {rcode})')}",
             "<= 90 s, <= 300 MB (60 min, 120 tests)"),
            (f"rigtwin info, {minutes:.1f} min", f"{icpu:.2f} s CPU, {irss:.0f} MB"
             f"{ok.get(icode, f' (exit {icode})')}", "<= 2 s (60 min)"),
            ("rigtwin info --verify", f"{vcpu:.2f} s CPU, {vrss:.0f} MB"
             f"{ok.get(vcode, f' (exit {vcode})')}", "(every chunk CRC-checked)"),
        ]
        widths = [max(len(r[i]) for r in rows) for i in range(3)]
        for r in rows:
            print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


if __name__ == "__main__":
    main()
