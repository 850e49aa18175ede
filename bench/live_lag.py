"""``rigtwin live`` lag and CPU on python-can's virtual bus at the rig's full rate.

The rig emulator sends a mass-release test (STRAIN and ACCEL at 2 kHz, RIG_STATUS at 50 Hz,
4,050 frames/s) on a virtual bus; ``rigtwin live`` (its ``main``, in this process) records it
with the trigger armed and runs the online twin; the second and third configurations also
stream the dashboard to an ``.rrd`` file, with the twin in a child process (the default) or in
a thread of the recording process. Lag: from each STRAIN frame's receive
stamp (the wire time the emulator's node stamps; a virtual bus keeps it) to its simulated
partner having been logged, over every simulated sample. CPU: process CPU time / wall time (per
core of this machine), and per thread from ``/proc/self/task`` (sampled while the threads live),
as % of one core; the twin's child process reports its own CPU time. The emulator runs in the
recording process (a virtual bus does not cross processes), so it shares that GIL.

    python bench/live_lag.py                 # three configurations, 3 s after the release
    python bench/live_lag.py --post 5 --repeats 3
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can
import numpy as np
from can.interfaces import virtual

from emulator.rig import EmulatorConfig, RigEmulator
from rigtwin.commands import live

_TICK = os.sysconf("SC_CLK_TCK")


class ThreadCpu:
    """Samples utime+stime of every thread of this process until stopped (keeps the last)."""

    def __init__(self, period_s: float = 0.1) -> None:
        self.cpu_s: dict[int, tuple[str, float]] = {}
        self._base: dict[int, float] = {}
        self._stop = threading.Event()
        self._period = period_s
        self._sample(base=True)
        self._thread = threading.Thread(target=self._run, name="bench-cpu", daemon=True)
        self._thread.start()

    def _sample(self, base: bool = False) -> None:
        names = {t.native_id: t.name for t in threading.enumerate()}
        for tid_s in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid_s}/stat") as f:
                    stat = f.read()
                with open(f"/proc/self/task/{tid_s}/comm") as f:
                    comm = f.read().strip()
            except OSError:
                continue  # the thread just ended
            fields = stat.rsplit(")", 1)[1].split()
            cpu = (int(fields[11]) + int(fields[12])) / _TICK
            tid = int(tid_s)
            comm = names.get(tid, comm)
            if base:
                self._base[tid] = cpu
            else:
                self.cpu_s[tid] = (comm, cpu - self._base.get(tid, 0.0))

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            self._sample()

    def stop(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join()
        self._sample()
        out: dict[str, float] = {}
        for comm, cpu in self.cpu_s.values():
            key = _group(comm)
            out[key] = out.get(key, 0.0) + cpu
        return out


def _group(comm: str) -> str:
    if comm.startswith("rigtwin-online"):
        return "twin"
    if comm.startswith("rig-emulator"):
        return "emulator"
    if comm.startswith("bench-cpu"):
        return "sampler"
    if comm == "MainThread":
        return "receive (main)"
    return "other (rerun, numba)"


def run_once(dashboard: bool, twin_in: str, post_s: float, seed: int, tmp: Path,
             extra: list[str] | None = None, experiment: str = "mass-release-2"
             ) -> dict[str, Any]:
    channel = f"bench-live-{os.getpid()}-{int(dashboard)}-{twin_in}"
    # a rocking test needs its hands-on phase (2.5 s) and some rest before it in the history
    pre_s = 3.0 if experiment == "rocking" else 1.5
    cfg = EmulatorConfig(experiment=experiment, seed=seed, pre_s=pre_s, post_s=post_s + 0.5,
                         realtime=True,
                         cache_dir=Path.home() / ".cache" / "rigtwin" / "emulator")
    summary_path = tmp / f"summary-{int(dashboard)}.json"
    argv = ["-i", "virtual", "-c", channel, "-o", str(tmp / f"live-{int(dashboard)}.mcap"),
            "--pre", "1.0", "--post", str(post_s), "--max-triggers", "1",
            "--duration", str(post_s + 20), "--summary-json", str(summary_path), "-q",
            "--sim-out", str(tmp / f"sim-{int(dashboard)}.npz"),
            "--twin-in", twin_in, "--experiment", experiment]
    if dashboard:
        argv += ["--rrd", str(tmp / "live.rrd")]
    argv += extra or []
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                 preserve_timestamps=True) as tx:
        emu = RigEmulator(tx, cfg)
        _ = emu.schedule

        def go() -> None:
            while len(virtual.channels.get(channel, [])) < 2:
                time.sleep(0.002)
            emu.start()

        threading.Thread(target=go, daemon=True).start()
        cpu = ThreadCpu()
        wall0 = time.monotonic()
        with contextlib.redirect_stdout(io.StringIO()):
            code = live.main(argv)
        wall = time.monotonic() - wall0
        threads = cpu.stop()
        report = emu.wait(timeout=30.0)
        emu.close()
    if code != 0:
        raise SystemExit(f"rigtwin live exited {code}")
    s = json.loads(summary_path.read_text())
    sim = np.load(tmp / f"sim-{int(dashboard)}.npz")
    since_ms = (sim["t_ns"][sim["simulated"]] - s["tests"][0]["release_t_ns"]) * 1e-6
    lag = sim["lag_ms"]
    early = since_ms < 100.0
    # the first 0.1 s waits for the release to be confirmed: shown apart from the steady state
    s["early_p50_ms"] = float(np.median(lag[early])) if early.any() else math.nan
    s["steady_p99_ms"] = float(np.percentile(lag[~early], 99)) if (~early).any() else math.nan
    s["threads_cpu_s"] = threads
    # a late sender stamps its frames with the time they were due: that lateness is lag too
    s["send_late_ms"] = (report.send_error_p99_s * 1e3, report.send_error_max_s * 1e3)
    s["bench_wall_s"] = wall
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--post", type=float, default=3.0, help="seconds after the release")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--experiment", default="mass-release-2",
                    choices=("mass-release-1", "mass-release-2", "rocking"),
                    help="emulated test (rocking: the hand-torque fit runs at the hands-off)")
    ap.add_argument("--live-args", default="", metavar="ARGS",
                    help="extra 'rigtwin live' options for every run, e.g. "
                         "'--dashboard-interval 0.01 --step-interval 0.005'")
    ap.add_argument("--configs", default="twin,rrd,thread", metavar="LIST",
                    help="which configurations, of: twin, rrd, thread (default: %(default)s)")
    args = ap.parse_args()
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    for var in ("DISPLAY", "WAYLAND_DISPLAY"):  # file sink only: no viewer window
        os.environ.pop(var, None)
    rows = []
    known = {"twin": ("twin only", False, "process"),
             "rrd": ("twin + rrd dashboard", True, "process"),
             "thread": ("twin + rrd, thread", True, "thread")}
    configs = [known[c] for c in args.configs.split(",")]
    with tempfile.TemporaryDirectory(prefix="live-lag-") as d:
        for rep in range(args.repeats):
            for name, dash, twin_in in configs:
                rows.append((name, rep, run_once(dash, twin_in, args.post, args.seed, Path(d),
                                                 args.live_args.split(), args.experiment)))
    cores = len(os.sched_getaffinity(0))
    print(f"rigtwin live on a virtual bus, full rate (4,050 frames/s), {args.experiment}, "
          f"{args.post:g} s after the release; {cores} cores, load average "
          f"{os.getloadavg()[0]:.1f}")
    head = (f"{'configuration':<22}{'samples':>8}{'p50 ms':>8}{'p99 ms':>8}{'max ms':>8}"
            f"{'drops':>6}{'CPU/core':>10}{'receive':>9}{'emulator':>10}{'twin thr':>10}"
            f"{'twin proc':>11}{'send late p99/max':>19}{'0-0.1 s p50':>12}{'later p99':>10}")
    print(head)
    print("-" * len(head))
    for name, _rep, s in rows:
        lag, cpu, th = s["lag"], s["cpu"], s["threads_cpu_s"]
        wall = cpu["wall_s"]

        def pct(v: float, wall: float = wall) -> str:
            return f"{100 * v / wall:.0f} %"

        print(f"{name:<22}{lag['samples']:>8}{lag['p50_ms']:>8.1f}{lag['p99_ms']:>8.1f}"
              f"{lag['max_ms']:>8.1f}{s['dropped']:>6}{100 * cpu['process_per_core']:>8.0f} %"
              f"{pct(th.get('receive (main)', 0.0)):>9}{pct(th.get('emulator', 0.0)):>10}"
              f"{pct(cpu['twin_thread_s']):>10}{pct(cpu['twin_process_s']):>11}"
              f"{s['send_late_ms'][0]:>10.1f}/{s['send_late_ms'][1]:.1f} ms"
              f"{s['early_p50_ms']:>12.1f}{s['steady_p99_ms']:>10.1f}")
    print("CPU/core: CPU time of this process and the twin's child process / wall / cores; the "
          "other columns: % of one core over the same wall time (twin thr: the twin's worker "
          "thread, in whichever process; twin proc: the whole child process); send late: how "
          "far the emulator's sender fell behind its schedule (included in the lag); 0-0.1 s p50: "
          "median lag of the samples in the first 0.1 s after the release (they wait for it to "
          "be confirmed); later p99: p99 of the others")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
