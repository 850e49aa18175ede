"""A one-test ``rigtwin replay`` loads only what it uses: no scipy.signal, scipy.integrate,
scipy.optimize or scipy.stats (over a second of imports together) and no numba kernel (the
numpy loop is picked for a single run; twin.analysis.replay.pick_exact_backend)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("scipy.signal", "scipy.integrate", "scipy.optimize", "scipy.stats", "numba",
         "matplotlib", "rerun", "dask", "pyarrow")

_CHILD = """
import json, sys
from rigtwin.cli import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def test_one_test_replay_imports_no_heavy_module(tmp_path: Path) -> None:
    rec = tmp_path / "mass-release-2.mcap"
    shutil.copy(REPO / "recordings" / "mass-release-2.mcap", rec)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-c", _CHILD, "replay", str(rec), "-q"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["code"] == 0
    assert (tmp_path / "mass-release-2.summary.json").is_file()
    loaded = [m for m in out["modules"] if any(m == h or m.startswith(h + ".") for h in HEAVY)]
    assert loaded == []
