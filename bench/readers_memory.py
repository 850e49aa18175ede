"""Peak memory and time to the first frame of the streaming readers, by recording length.

Writes rig-shaped recordings (2 kHz STRAIN and ACCEL, 50 Hz RIG_STATUS, raw frames and decoded
signals, ~1 s chunks, a release 2 s in) of each length in a temp dir, then runs, each in a
fresh subprocess so peak RSS is its own:

* ``play``: the player's frame stream up to the first frame, then to the end (no bus: the
  schedule is what costs memory);
* ``play-old``: the old way, every frame read into a list first;
* ``replay``: ``load_measured`` (the analysis window only), and ``replay-old``: every sample.

    PYTHONPATH=. .venv/bin/python bench/readers_memory.py            # 60 s and 180 s
    PYTHONPATH=. .venv/bin/python bench/readers_memory.py 10 60
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from daq.schema import (
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    RAW_SCHEMA,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    RawFrame,
    signal_schema,
)

T0_NS = 1_700_000_000_000_000_000
SIGNALS = {"STRAIN": ("axle_left_mV", "axle_right_mV", "output_shaft_mV"),
           "ACCEL": ("bar_left_m_per_s2", "bar_right_m_per_s2", "pinion_tangential_m_per_s2")}


def write(path: Path, seconds: float) -> None:
    rng = np.random.default_rng(1)
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=2 * 1024 * 1024, compression=CompressionType.ZSTD)
        w.start("rigtwin", "bench")
        raw = w.register_channel(RAW_TOPIC, "json", w.register_schema(
            RAW_SCHEMA_NAME, "jsonschema", json.dumps(RAW_SCHEMA).encode()))
        ev = w.register_channel("/events", "json", w.register_schema(
            EVENT_SCHEMA_NAME, "jsonschema", json.dumps(EVENT_SCHEMA).encode()))
        ch = {}
        for name, sigs in SIGNALS.items():
            sch = signal_schema(name, {s: "" for s in sigs})
            ch[name] = w.register_channel(f"/signals/{name}", "json", w.register_schema(
                sch["title"], "jsonschema", json.dumps(sch).encode()))
        w.add_metadata("rigtwin.test", {"experiment": "mass-release-1"})
        rel = T0_NS + 2_000_000_000
        w.add_message(ev, rel, json.dumps({"timestamp_ns": rel, "kind": "release"}).encode(),
                      rel)
        for k in range(round(seconds * 2000)):
            t = T0_NS + k * 500_000
            for name, fid in (("STRAIN", 0x110), ("ACCEL", 0x120)):
                w.add_message(raw, t, RawFrame(t, fid, bytes(8), channel="vcan0").to_json(), t)
                vals = dict(zip(SIGNALS[name], rng.normal(size=3).round(3).tolist(),
                                strict=True))
                w.add_message(ch[name], t, json.dumps({"timestamp_ns": t, "rx_timestamp_ns": t,
                                                       "counter": k % 256, **vals}).encode(), t)
        w.finish()


def child(mode: str, path: str) -> None:
    t0 = time.perf_counter()
    first = None
    n = 0
    if mode == "play":
        from daq.readers import open_source

        with open_source(path) as src:
            for _t, _m in src.bus_frames():
                if first is None:
                    first = time.perf_counter() - t0
                n += 1
    elif mode == "play-old":
        from daq.export import frame_to_message
        from daq.mcapio import iter_raw

        msgs = [frame_to_message(f) for f in list(iter_raw(path))]
        first = time.perf_counter() - t0
        n = len(msgs)
    elif mode == "replay":
        from twin.analysis.measured import load_measured

        n = int(load_measured(path).block("STRAIN").t_ns.size)
    elif mode == "replay-old":
        from twin.analysis.measured import load_measured

        n = int(load_measured(path, pre_s=1e6, post_s=1e6).block("STRAIN").t_ns.size)
    wall = time.perf_counter() - t0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"mode": mode, "n": n, "first_s": first, "wall_s": wall,
                      "peak_rss_mb": rss_mb}))


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3])
        return
    lengths = [float(a) for a in sys.argv[1:]] or [60.0, 180.0]
    print(f"{'length':>7} {'mode':<11}{'items':>9}{'first frame s':>15}{'wall s':>9}"
          f"{'peak RSS MB':>13}")
    with tempfile.TemporaryDirectory() as tmp:
        for secs in lengths:
            path = Path(tmp) / f"rec-{secs:g}s.mcap"
            write(path, secs)
            for mode in ("play", "play-old", "replay", "replay-old"):
                out = subprocess.run([sys.executable, __file__, "--child", mode, str(path)],
                                     capture_output=True, text=True, check=True).stdout
                r = json.loads(out)
                first = "" if r["first_s"] is None else f"{r['first_s']:.3f}"
                print(f"{secs:>6g}s {mode:<11}{r['n']:>9}{first:>15}{r['wall_s']:>9.2f}"
                      f"{r['peak_rss_mb']:>13.0f}", flush=True)
            path.unlink()


if __name__ == "__main__":
    main()
