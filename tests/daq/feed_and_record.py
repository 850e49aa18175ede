"""Run ``rigtwin record`` on a virtual bus with an in-process sensor node (test helper).

python-can's ``virtual`` bus only connects buses of one process, so this script runs the real
``rigtwin record`` entry point and, in a thread, a STRAIN node at ``--rate`` Hz that starts once
the recording file exists (the bus is open by then). Frame ``i`` carries counter ``i % 256`` and
``axle_left_mV = (i // 256) * 0.001``, so a reader can number every frame.

    python feed_and_record.py CHANNEL RATE_HZ -- RECORD-ARGS...
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import can
import cantools

from daq.schema import DEFAULT_DBC
from rigtwin.cli import main


def frame_index(counter: int, axle_left_mV: float) -> int:
    return round(axle_left_mV * 1000) * 256 + counter


def _feed(channel: str, rate_hz: float, out: Path) -> None:
    db = cantools.database.load_file(str(DEFAULT_DBC))
    st = db.get_message_by_name("STRAIN")
    bus = can.Bus(interface="virtual", channel=channel)
    while not out.exists():
        time.sleep(0.005)
    t0 = time.perf_counter()
    i = 0
    while True:
        data = st.encode({"output_shaft_mV": 0.0, "axle_left_mV": (i // 256) * 0.001,
                          "axle_right_mV": 0.0, "counter": i % 256, "overload_output_shaft": 0,
                          "overload_axle_left": 0, "overload_axle_right": 0})
        bus.send(can.Message(arbitration_id=st.frame_id, data=data, is_extended_id=False))
        i += 1
        delay = t0 + i / rate_hz - time.perf_counter()
        if delay > 0:
            time.sleep(delay)


if __name__ == "__main__":
    channel, rate = sys.argv[1], float(sys.argv[2])
    rest = sys.argv[sys.argv.index("--") + 1:]
    out = Path(rest[rest.index("-o") + 1])
    threading.Thread(target=_feed, args=(channel, rate, out), daemon=True).start()
    sys.exit(main(["record", "-i", "virtual", "-c", channel, *rest]))
