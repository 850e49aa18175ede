"""Import and read speed of CAN logs (python-can formats) against the shipped recording.

Prints, per format, frames/s of one LogSource pass over frames, of a decoded pass (samples)
and of ``rigtwin import`` (the recorder writing MCAP). Run: ``python bench/log_import.py``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from daq.export import export
from daq.logimport import import_log
from daq.logsource import LogSource

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "recordings" / "mass-release-1.mcap"


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        for fmt in ("candump", "asc", "blf", "csv", "trc", "db"):
            log, n = export(SRC, fmt, Path(d) / f"x.{fmt}" if fmt != "candump"
                            else Path(d) / "x.log")
            with LogSource(log) as src:
                t = time.perf_counter()
                sum(1 for _ in src.frames())
                t_frames = time.perf_counter() - t
                t = time.perf_counter()
                sum(1 for _ in src.samples())
                t_samples = time.perf_counter() - t
            t = time.perf_counter()
            import_log(log, Path(d) / f"{fmt}.mcap")
            t_import = time.perf_counter() - t
            print(f"{fmt:<8} {n} frames, {log.stat().st_size / 1e6:5.2f} MB: frames "
                  f"{n / t_frames / 1e3:6.1f} k/s, decoded {n / t_samples / 1e3:6.1f} k/s, "
                  f"import {n / t_import / 1e3:6.1f} k/s")


if __name__ == "__main__":
    main()
