"""Issue 11's figures in one run: format 2 (protobuf MCAP) in both layouts, per-sample and
batched, side by side, beside BLF and MF4.

One emulated rig test (``mass-release-2``, 20 s before and 40 s after the release: 60 s at
the full rig rate, 243k frames, computed by the emulator without real time) is written
through :class:`daq.recorder.Recorder` (raw + decoded, format 2, each layout), through python-can's
``BLFWriter``, and as MF4 by asammdf. Then:

- file size of each, and the ratio to BLF;
- recorder CPU per frame (``on_frame``, one core, no bus; best of ``--repeat`` runs of
  each layout, interleaved), scaled to 9,000 frames/s
  (``bench/daq_throughput.py`` measures it on a live virtual bus);
- ``rigtwin replay`` of the MCAP and of the BLF in a subprocess: CPU seconds and peak RSS;
- decoded-signal read speed: ``McapSource.signal_table`` (values/s over every signal of
  every message) against asammdf's ``extract_bus_logging`` + reading every signal of the MF4;
- ``rigtwin info`` (``read_info``; ``--verify`` CRC-checks every chunk) of the 60 s file and
  of a long one: ``--long-minutes`` of the generated stream of :mod:`bench.format` (default
  60, 2 with ``--quick``), written through the Recorder, with a magnet release every 30 s;
  ``rigtwin replay`` of the long one replays every test (one summary each).

The MF4 side: asammdf must NOT be installed in the project venv (python-can imports it on
every ``import can`` when present: +0.3 s per process). Install it apart::

    pip install --target /work/mf4libs asammdf

and the MF4 steps run in a subprocess with ``PYTHONPATH=/work/mf4libs`` (``--mf4-libs DIR``;
skipped with a note when the directory is missing).

    python bench/recording_format.py            # the full table (60 s test + 60 min long file)
    python bench/recording_format.py --quick    # 2 min long file, no BLF replay

CPU figures are ``process_time`` (this process) or the children's rusage (subprocesses),
one core each.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import cantools

from daq.mcapinfo import read_info
from daq.mcapio import McapSource
from daq.recorder import Recorder
from daq.schema import DEFAULT_DBC
from emulator.config import EmulatorConfig
from emulator.rig import RigEmulator

REPO = Path(__file__).resolve().parents[1]
T0_NS = 1_800_000_000_000_000_000
RATES = {"STRAIN": 2000.0, "ACCEL": 2000.0, "RIG_STATUS": 50.0}
FULL_BUS_FPS = 9000

# run in a subprocess with asammdf on the path: write the BLF's frames as MF4, then decode
_MF4_SCRIPT = r"""
import json, sys, time
import can
from asammdf import MDF
blf, mf4, dbc = sys.argv[1:4]
with can.MF4Writer(mf4) as w:
    for m in can.BLFReader(blf):
        w.on_message_received(m)
t0 = time.process_time()
mdf = MDF(mf4)
dec = mdf.extract_bus_logging({"CAN": [(dbc, 0)]})
n = 0
# every decoded signal once: channels_db lists each under several names; masters are time
for gi, group in enumerate(dec.groups):
    master = dec.masters_db.get(gi)
    for ci, ch in enumerate(group.channels):
        if ci != master:
            n += dec.get(group=gi, index=ci, raw=True).samples.size
s = time.process_time() - t0
import os
print(json.dumps({"bytes": os.path.getsize(mf4), "values": n, "read_s": s}))
"""


def test_frames(pre_s: float, post_s: float) -> list[can.Message]:
    """An emulated mass-release test as received frames (exact wire times from T0_NS)."""
    em = RigEmulator(None, EmulatorConfig(pre_s=pre_s, post_s=post_s))
    return [can.Message(timestamp=(T0_NS + round((f.t_s + pre_s) * 1e9)) / 1e9,
                        arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False,
                        channel="can0") for f in em.schedule]


def record(frames: Iterator[can.Message] | list[can.Message], path: Path,
           layout: str = "per-sample") -> tuple[int, float]:
    """Frames through the Recorder (format 2, ``layout``); (frames, CPU s of on_frame)."""
    n, cpu = 0, 0.0
    with Recorder(path, fsync=False, sample_rates_hz=RATES, layout=layout) as rec:
        t0 = time.process_time()
        for m in frames:
            rec.on_frame(m)
            n += 1
        cpu = time.process_time() - t0
    return n, cpu


def long_stream(minutes: float, test_s: float = 30.0) -> Iterator[can.Message]:
    """bench/format.py's generated rig stream with RIG_STATUS's magnets released once per
    ``test_s`` (120 tests in 60 min)."""
    sys.path.insert(0, str(REPO / "bench"))
    from format import rig_stream  # lazy: a bench script beside this one

    db = cantools.database.load_file(str(DEFAULT_DBC))
    assert isinstance(db, cantools.database.can.Database)
    status = db.get_message_by_name("RIG_STATUS")
    for m in rig_stream(minutes * 60):
        if m.arbitration_id == status.frame_id:
            v: dict[str, Any] = dict(status.decode(bytes(m.data), decode_choices=False))  # type: ignore[arg-type]
            t = (m.timestamp * 1e9 - T0_NS) / 1e9
            held = int((t % test_s) < test_s / 3)  # held for a third, then released
            v["magnet_left"] = v["magnet_right"] = held
            v["test_id"] = int(t // test_s) + 1
            m.data = bytearray(status.encode(v))
        yield m


# peak RSS from the child itself: VmHWM of its own address space. (wait4's ru_maxrss is not
# usable: Linux carries the forking parent's high-water mark into the child at exec.)
_HWM = ("import atexit, sys\n"
        "def _hwm():\n"
        "    for line in open('/proc/self/status'):\n"
        "        if line.startswith('VmHWM:'):\n"
        "            print('@@' + line.split()[1], file=sys.stderr)\n"
        "atexit.register(_hwm)\n")
_RUN_MODULE = _HWM + ("import runpy\nsys.argv = sys.argv[1:]\n"
                      "runpy.run_module(sys.argv[0], run_name='__main__', alter_sys=True)\n")


def timed_child(cmd: list[str], env: dict[str, str] | None = None
                ) -> tuple[float, float, str, int]:
    """CPU seconds (its rusage), peak RSS in MB (its VmHWM), stdout and exit code of
    ``python -c CODE ARGS`` or ``python -m MODULE ARGS`` run in a subprocess."""
    if cmd[1] == "-m":
        cmd = [cmd[0], "-c", _RUN_MODULE, *cmd[2:]]
    else:
        cmd = [cmd[0], "-c", _HWM + cmd[2], *cmd[3:]]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                         text=True)
    out, err = p.communicate()  # pipes drained while it runs
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = ru.ru_utime + ru.ru_stime - timed_child.cpu_so_far  # type: ignore[attr-defined]
    timed_child.cpu_so_far += cpu  # type: ignore[attr-defined]
    hwm = [line for line in err.splitlines() if line.startswith("@@")]
    if p.returncode:
        print(f"  ! {' '.join(cmd[3:6])}... exited {p.returncode}: {err.strip()[-300:]}")
    return cpu, int(hwm[-1][2:]) / 1024 if hwm else float("nan"), out, p.returncode


timed_child.cpu_so_far = 0.0  # type: ignore[attr-defined]


def replay(rec: Path, out: Path) -> tuple[float, float, int]:
    out.mkdir(exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cpu, rss, _out, code = timed_child(
        [sys.executable, "-m", "rigtwin.cli", "replay", str(rec), "--out-dir", str(out),
         "--force"], env)
    return cpu, rss, code


def info_child(rec: Path, *, verify: bool) -> tuple[float, float, str, int]:
    """``rigtwin info`` (``--verify``: every chunk checked) in a subprocess, imports included."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return timed_child([sys.executable, "-m", "rigtwin.cli", "info", str(rec),
                        *(["--verify"] if verify else [])], env)


LAYOUTS = ("per-sample", "batched")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 min long file, no BLF replay")
    ap.add_argument("--long-minutes", type=float, default=None,
                    help="length of the long recording (default 60, --quick 2; 0: none)")
    ap.add_argument("--repeat", type=int, default=2,
                    help="recorder CPU: best of this many runs per layout (interleaved)")
    ap.add_argument("--mf4-libs", type=Path, default=Path("/work/mf4libs"),
                    help="directory with asammdf installed (pip install --target DIR)")
    args = ap.parse_args()
    minutes = args.long_minutes if args.long_minutes is not None else (2 if args.quick else 60)
    rows: list[tuple[str, ...]] = []  # what, per-sample, batched, BLF / MF4, target

    frames = test_frames(20.0, 40.0)
    n = len(frames)
    print(f"test recording: {n} frames, 60 s ({n / 60:.0f} frames/s)")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        recs = {lay: d / f"test-{lay}.mcap" for lay in LAYOUTS}
        blf, mf4 = d / "test.blf", d / "test.mf4"
        cpu_by: dict[str, float] = {}
        for k in range(max(1, args.repeat)):  # interleaved: both see the same machine load
            for lay in LAYOUTS:
                path = recs[lay] if k == 0 else d / f"again-{lay}-{k}.mcap"
                _n, c = record(frames, path, lay)
                cpu_by[lay] = min(c, cpu_by.get(lay, c))
                if k:
                    path.unlink()
        t0 = time.process_time()
        with can.BLFWriter(str(blf)) as w:
            for m in frames:
                w.on_message_received(m)
        blf_cpu = time.process_time() - t0
        del frames
        mf4_res: dict[str, float] | None = None
        if (args.mf4_libs / "asammdf").is_dir():
            env = dict(os.environ, PYTHONPATH=f"{args.mf4_libs}")
            _c, _r, out, code = timed_child(
                [sys.executable, "-c", _MF4_SCRIPT, str(blf), str(mf4), str(DEFAULT_DBC)], env)
            mf4_res = json.loads(out) if code == 0 and out.strip() else None
        mf4_note = "(no asammdf: --mf4-libs)" if mf4_res is None else ""
        bsize = blf.stat().st_size
        msize = f"{mf4_res['bytes'] / 1e6:.2f} MB" if mf4_res else mf4_note
        rows.append(("file size, 60 s raw + decoded",
                     *(f"{recs[lay].stat().st_size / 1e6:.2f} MB = "
                       f"{recs[lay].stat().st_size / bsize:.2f}x BLF" for lay in LAYOUTS),
                     f"BLF {bsize / 1e6:.2f} MB, MF4 {msize}", "<= 2x BLF"))
        us = {lay: cpu_by[lay] / n * 1e6 for lay in LAYOUTS}
        rows.append(("recorder CPU at 9,000 frames/s",
                     *(f"{us[lay] * FULL_BUS_FPS / 1e4:.1f} % ({us[lay]:.1f} µs/frame)"
                       for lay in LAYOUTS),
                     f"BLFWriter {blf_cpu / n * 1e6:.1f} µs/frame (raw only)", "<= 15 %"))
        got = [replay(recs[lay], d / f"out-{lay}") for lay in LAYOUTS]
        bl = "skipped (--quick)"
        if not args.quick:
            bcpu, brss, bcode = replay(blf, d / "outb")
            bl = f"BLF {bcpu:.2f} s, {brss:.0f} MB" + ("" if bcode == 0 else " (failed)")
        rows.append(("rigtwin replay, 60 s", *(f"{c:.2f} s, {r:.0f} MB" +
                                               ("" if code == 0 else " (failed)")
                                               for c, r, code in got),
                     bl, "<= 1.5 s, <= 200 MB"))
        speed = []
        for lay in LAYOUTS:
            with McapSource(recs[lay]) as src:
                t0 = time.process_time()
                vals = sum(v[2].size for v in src.signal_table().values())
                col_s = time.process_time() - t0
            speed.append(f"{vals / col_s / 1e6:.2f} M/s ({vals} values, {col_s:.2f} s)")
        mf = (f"asammdf {mf4_res['values'] / mf4_res['read_s'] / 1e6:.2f} M/s "
              f"({mf4_res['values']} values, {mf4_res['read_s']:.2f} s)") if mf4_res else mf4_note
        rows.append(("decoded-signal read speed", *speed, mf, ">= 5 M samples/s"))
        frame_speed = []
        for lay in LAYOUTS:
            with McapSource(recs[lay]) as src:
                t0 = time.process_time()
                nf = sum(1 for _ in src.bus_frames())
                frame_speed.append(f"{nf / (time.process_time() - t0) / 1e3:.0f} k frames/s")
        rows.append(("raw frames read (play's bus_frames)", *frame_speed, "", ""))
        info_s = []
        for lay in LAYOUTS:
            t0 = time.process_time()
            read_info(recs[lay], verify=False)
            t1 = time.process_time()
            read_info(recs[lay], verify=True)
            info_s.append(f"{t1 - t0:.2f} s, --verify {time.process_time() - t1:.2f} s")
        rows.append(("rigtwin info (read_info), 60 s", *info_s, "", ""))
        if minutes > 0:
            longs = {lay: d / f"long-{lay}.mcap" for lay in LAYOUTS}
            cols_i, cols_r = [], []
            for lay, long in longs.items():
                ln, _lcpu = record(long_stream(minutes), long, lay)
                icpu, irss, _o, icode = info_child(long, verify=False)
                vcpu, _r, _o, _c = info_child(long, verify=True)
                info = read_info(long, verify=False)
                cols_i.append(f"{icpu:.2f} s, {irss:.0f} MB ({long.stat().st_size / 1e6:.0f} "
                              f"MB, {info.chunk_count} chunks; --verify {vcpu:.2f} s)"
                              + ("" if icode == 0 else " (failed)"))
                out = d / f"outl-{lay}"
                cpu, rss, code = replay(long, out)
                done = len(list(out.glob(f"{long.stem}.*.summary.json")))
                cols_r.append(f"{cpu:.2f} s, {rss:.0f} MB, {done} summaries"
                              + ("" if code == 0 else " (failed)"))
            rows.append((f"rigtwin info, {minutes:g} min", *cols_i,
                         f"recorded {ln} frames", "<= 2 s (60 min)"))
            rows.append((f"rigtwin replay, {minutes:g} min, {minutes * 2:g} tests", *cols_r, "",
                         "<= 90 s, <= 300 MB (60 min)"))
    heads = ("what", *LAYOUTS, "BLF / MF4", "target")
    widths = [max(len(r[i]) for r in [heads, *rows]) for i in range(len(heads))]
    for r in [heads, *rows]:
        print("  ".join(c.ljust(x) for c, x in zip(r, widths, strict=True)))


if __name__ == "__main__":
    main()
