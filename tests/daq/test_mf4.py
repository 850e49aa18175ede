"""MF4 (ASAM MDF 4, CANedge-style bus logging) in and out, through python-can's asammdf extra.

asammdf stays out of the dev environment: once importable, python-can imports it (and pandas) on
every ``import can``, seconds per process on this suite's many subprocesses. ``make`` installs it
into ``.venv/mf4libs`` (``pip install --target``); these tests run the MF4 side in a subprocess
with that directory appended to ``sys.path`` (after the venv, so the venv's numpy wins), and
compare with what this process reads from the same test as BLF.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from daq.export import frame_to_message
from daq.readers import open_source
from twin.analysis.measured import load_measured

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "recordings" / "mass-release-1.mcap"
LIBS = Path(os.environ.get("RIGTWIN_MF4_LIBS", REPO / ".venv" / "mf4libs"))

pytestmark = pytest.mark.skipif(not (LIBS / "asammdf").is_dir(),
                                reason=f"asammdf not installed in {LIBS} (make does it)")

# In the child: export the shipped test to MF4 with rigtwin's exporter (python-can's MF4Writer),
# read it back with python-can's own MF4Reader and through rigtwin's analysis.
CHILD = r"""
import json, sys
sys.path.append(sys.argv[1])
import can
from daq.export import export
from twin.analysis.measured import load_measured
out, count = export(sys.argv[2], "mf4", sys.argv[3])
frames = [(round(m.timestamp * 1e6), m.arbitration_id, bytes(m.data).hex())
          for m in can.MF4Reader(out)]
m = load_measured(out)
print(json.dumps({
    "count": count, "frames": frames, "release_t_ns": m.release_t_ns,
    "experiment": m.experiment, "masses_kg": list(m.masses_kg),
    "blocks": {k: {"t_ns": b.t_ns.tolist(),
                   "values": {s: v.tolist() for s, v in b.values.items()}}
               for k, b in m.blocks.items()},
}))
"""


@pytest.fixture(scope="module")
def mf4_side(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    out = tmp_path_factory.mktemp("mf4") / "test.mf4"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    res = subprocess.run([sys.executable, "-c", CHILD, str(LIBS), str(SHIPPED), str(out)],
                         capture_output=True, text=True, env=env, timeout=600, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    data: dict[str, object] = json.loads(res.stdout)
    return data


def test_mf4_round_trip_gives_the_frames(mf4_side: dict[str, object]) -> None:
    with open_source(SHIPPED) as src:
        want = [(round(f.t_ns / 1000), f.arbitration_id, bytes(f.data).hex())
                for f in src.frames()]
    got = [tuple(x) for x in mf4_side["frames"]]  # type: ignore[attr-defined]
    assert mf4_side["count"] == len(want)
    assert [g[1:] for g in got] == [w[1:] for w in want]  # ids and data, in order
    # MF4 stores times as float seconds from the file start: within a µs
    assert max(abs(g[0] - w[0]) for g, w in zip(got, want, strict=True)) <= 1


def test_an_mf4_of_the_test_analyses_as_its_blf(mf4_side: dict[str, object],
                                                tmp_path: Path) -> None:
    blf = tmp_path / "test.blf"
    with open_source(SHIPPED) as src:
        w = can.BLFWriter(blf)
        for f in src.frames():
            w.on_message_received(frame_to_message(f))
        w.stop()
    ref = load_measured(blf)
    assert mf4_side["experiment"] == ref.experiment
    assert tuple(mf4_side["masses_kg"]) == ref.masses_kg  # type: ignore[call-overload]
    # both hold µs: the release and every sample time agree to two roundings
    assert abs(int(mf4_side["release_t_ns"]) - ref.release_t_ns) <= 2000  # type: ignore[call-overload]
    blocks = mf4_side["blocks"]
    assert isinstance(blocks, dict) and set(blocks) == set(ref.blocks)
    for msg, b in ref.blocks.items():
        got = blocks[msg]
        np.testing.assert_allclose(np.array(got["t_ns"]), b.t_ns, rtol=0, atol=2000)
        for sig, v in b.values.items():
            np.testing.assert_array_equal(np.array(got["values"][sig], dtype=float), v)
