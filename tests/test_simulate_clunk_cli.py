"""``rigtwin simulate at-clunk``: JSON summary, PNG report, npz output and option errors."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from rigtwin.commands.simulate import main


def test_at_clunk_json_report_and_npz(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png, npz = tmp_path / "clunk.png", tmp_path / "clunk.npz"
    assert main(["at-clunk", "--duration", "4.6", "--json", "--report", str(png),
                 "--out", str(npz)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["experiment"] == "at-clunk" and info["variant"] == "baseline"
    assert info["model"] == "at-powertrain" and info["duration_s"] == pytest.approx(4.6)
    for mesh in ("trans_mesh", "fd_mesh"):
        assert 4.5 < info["first_separation_t_s"][mesh] < 4.52
        assert info["impact_bursts"][mesh]
    assert info["impacts"] and all(i["side"] == 1 for i in info["impacts"])
    assert all(i["side"] * i["rel_velocity_m_per_s"] > 0 for i in info["impacts"])
    assert set(info["peak_twist_rad"]) == {"input_shaft", "axle_left", "axle_right"}
    img = mpimg.imread(png)
    assert img.ndim == 3 and img.shape[0] > 800 and img.shape[1] > 1200
    assert float(np.std(img[..., :3])) > 0.05  # not a blank canvas
    with np.load(npz) as d:
        assert d["theta_rad"].shape == (10, d["t_s"].size)
        assert d["impact_t_s"].size == len(info["impacts"])


def test_at_clunk_variant_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["at-clunk", "--variant", "no-brake", "--duration", "5"]) == 0
    out = capsys.readouterr().out
    assert "variant no-brake" in out
    assert out.count("first separation none") == 2


@pytest.mark.parametrize("argv", [
    ["at-clunk", "--mass-left", "3"],
    ["at-clunk", "--solver", "radau"],
    ["at-clunk", "--model", "rig"],
    ["at-clunk", "--duration", "1.00003"],
    ["mass-release-2", "--variant", "baseline"],
    ["mass-release-2", "--report", "x.png"],
])
def test_bad_options_are_one_line_errors(argv: list[str],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("rigtwin simulate: error:") and "Traceback" not in err
