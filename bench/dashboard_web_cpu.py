"""CPU cost of serving the dashboard to a web viewer, per option (for a 2-core rig PC).

Figures are % of one core (process CPU time / wall time), of the rerun server process alone:

* ``live proxy``: :func:`twin.views.webviewer.start_live_web_viewer` (``rerun --serve-web --bind
  127.0.0.1 --port G --web-viewer-port P``, the gRPC proxy + web app), idle, then while a
  :class:`twin.views.dashboard.LiveDashboard` streams a 2 kHz test (twist, mV, simulated twist,
  gaps, residual in 20 ms batches; the logging process's own CPU is printed too), then idle
  again; with ``--browser`` also while headless Chromium shows the stream (Chromium excluded).
* ``file, static``: :func:`twin.views.webviewer.serve_rrd` (CORS file server + web app only).
* ``file via gRPC proxy``: ``rerun --serve-web --bind 127.0.0.1 FILE.rrd`` -- the option to avoid.

    python bench/dashboard_web_cpu.py [--seconds 10] [--browser]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from twin.views import webviewer
from twin.views.dashboard import LiveDashboard

TICK = os.sysconf("SC_CLK_TCK")
FS_HZ = 2000


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def percent(pid: int, seconds: float, during: Callable[[float], None] | None = None) -> float:
    c0, w0 = cpu_s(pid), time.monotonic()
    if during is None:
        time.sleep(seconds)
    else:
        during(seconds)
    return 100.0 * (cpu_s(pid) - c0) / (time.monotonic() - w0)


def stream(dash: LiveDashboard, seconds: float, batch: int) -> float:
    """Log a synthetic 2 kHz test in real time; returns this process's CPU %."""
    chans = ("axle_left", "axle_right", "output_shaft")
    dash.log_event(0, "release")
    dash.set_lash({"parking_pawl": 0.0038, "final_drive": 0.0019})
    c0, w0 = time.process_time(), time.monotonic()
    n = 0
    while time.monotonic() - w0 < seconds:
        t = (np.arange(n, n + batch, dtype=np.int64) * (1_000_000_000 // FS_HZ))
        x = np.sin(t * 1e-9 * 2 * np.pi * 1.4) * 1e-2
        meas = {ch: x * 1.05 for ch in chans}
        dash.log_measured(t, meas, {ch: 250 * v for ch, v in meas.items()})
        dash.log_simulated(t, {ch: x for ch in chans},
                           {"parking_pawl": x / 5, "final_drive": x / 10}, measured_rad=meas)
        n += batch
        ahead = n / FS_HZ - (time.monotonic() - w0)
        if ahead > 0:
            time.sleep(ahead)
    return 100.0 * (time.process_time() - c0) / (time.monotonic() - w0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--browser", action="store_true", help="also measure with headless Chromium")
    ap.add_argument("--batch-ms", type=float, default=20.0, help="samples per log call, in ms")
    a = ap.parse_args()
    batch = max(1, round(a.batch_ms * FS_HZ / 1000))
    s = a.seconds
    with LiveDashboard(web=True, spawn=False) as dash:
        viewer = dash._viewer
        assert viewer is not None
        pid = viewer.pid
        print(f"live proxy, idle, no viewer:          {percent(pid, s):5.1f} %")
        sdk: list[float] = []
        srv = percent(pid, s, lambda sec: sdk.append(stream(dash, sec, batch)))
        print(f"live proxy, streaming 2 kHz test:     {srv:5.1f} %  (logging process "
              f"{sdk[0]:.1f} % at {batch} samples per call)")
        print(f"live proxy, idle after the stream:    {percent(pid, s):5.1f} %")
        if a.browser:
            from tests.twin.views._chromium import Chromium, find_chromium

            exe = find_chromium()
            if exe is None:
                print("chromium not found; browser figures skipped")
            else:
                with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as tmp, \
                        Chromium(exe, Path(tmp) / "profile") as page:
                    assert dash.url is not None
                    page.navigate(dash.url)
                    srv = percent(pid, s, lambda sec: sdk.append(stream(dash, sec, batch)))
                    print(f"live proxy, streaming, browser open:  {srv:5.1f} %")
                    print(f"live proxy, idle, browser open:       {percent(pid, s):5.1f} %")
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "t.rrd"
        with LiveDashboard(rrd_path=rrd, spawn=False) as d:
            stream(d, 1.0, batch)
        with webviewer.serve_rrd(rrd) as v:
            time.sleep(1.0)
            print(f"file, static server + web app, idle:  {percent(v.pid, s):5.1f} %")
        port = webviewer.free_port()
        proc = subprocess.Popen([str(webviewer.rerun_binary()), "--serve-web", "--bind",
                                 webviewer.HOST, "--port", str(webviewer.free_port()),
                                 "--web-viewer-port", str(port), str(rrd)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(2.0)
            print(f"file via gRPC proxy, idle (avoid):    {percent(proc.pid, s):5.1f} %")
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
