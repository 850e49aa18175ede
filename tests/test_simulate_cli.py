"""``rigtwin simulate``: JSON summary fields, npz/csv contents and error handling."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from rigtwin.commands.simulate import main


def test_json_summary_fields(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mass-release-2", "--duration", "0.6", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert set(info) == {"experiment", "solver", "duration_s", "solve_wall_s", "impacts",
                         "peak_twist_rad", "kernel_load_s", "factorisation_s"}
    assert info["experiment"] == "mass-release-2"
    assert info["solver"] == "exact"
    assert info["duration_s"] == 0.6
    assert 0.0 < info["solve_wall_s"] < 60.0
    assert set(info["peak_twist_rad"]) == {"axle_left", "axle_right", "output_shaft"}
    assert all(v > 0 for v in info["peak_twist_rad"].values())
    # a second run in the process takes the factored model from the cache: no one-off costs
    assert main(["mass-release-2", "--duration", "0.6", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["factorisation_s"] == 0.0 and again["kernel_load_s"] == 0.0
    assert again["impacts"] == info["impacts"]
    assert info["impacts"]
    times = [i["t_s"] for i in info["impacts"]]
    assert times == sorted(times) and all(0.0 < t <= 0.6 for t in times)
    for imp in info["impacts"]:
        assert set(imp) == {"t_s", "element", "side", "rel_velocity_m_per_s"}
        assert imp["element"] in ("parking_pawl", "final_drive")
        assert imp["side"] in (1, -1)
        assert imp["side"] * imp["rel_velocity_m_per_s"] > 0


def test_npz_keys_and_shapes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.npz"
    assert main(["mass-release-1", "--duration", "0.2", "--dt", "0.001", "--out", str(out)]) == 0
    assert "impacts: none" in capsys.readouterr().out
    with np.load(out) as d:
        n = d["t_s"].size
        assert n == 201 and d["t_s"][-1] == pytest.approx(0.2)
        assert d["theta_rad"].shape == (10, n)
        assert d["omega_rad_per_s"].shape == (10, n)
        for key in ("twist_axle_left_rad", "twist_axle_right_rad", "twist_output_shaft_rad",
                    "gap_parking_pawl_m", "gap_final_drive_m"):
            assert d[key].shape == (n,)
        assert d["dof_names"].shape == (10,)
        assert d["impact_t_s"].size == 0
        # The twist channel is what its name says: ring minus hub.
        names = list(d["dof_names"])
        tw = d["theta_rad"][names.index("fd_ring")] - d["theta_rad"][names.index("hub_left")]
        assert np.allclose(d["twist_axle_left_rad"], tw, rtol=0, atol=1e-15)


def test_csv_export(tmp_path: Path) -> None:
    out = tmp_path / "run.csv"
    assert main(["mass-release-2", "--duration", "0.01", "--out", str(out)]) == 0
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:4] == ["t_s", "twist_axle_left_rad", "twist_axle_right_rad",
                           "twist_output_shaft_rad"]
    assert len(rows) == 1 + 21
    assert float(rows[-1][0]) == pytest.approx(0.01)


def test_errors_are_reported_without_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["mass-release-2", "--out", str(tmp_path / "run.txt")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rigtwin simulate: error:") and ".txt" in err
    with pytest.raises(SystemExit) as exc:  # a usage error now, refused by argparse
        main(["mass-release-1", "--mass-left", "-2"])
    assert exc.value.code == 2 and "argument --mass-left" in capsys.readouterr().err
    assert main(["mass-release-1", "--duration", "0.01", "--params", str(tmp_path)]) == 1
    assert "cannot read parameter file" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = = not toml\n")
    assert main(["mass-release-1", "--params", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rigtwin simulate: error:") and "bad.toml" in err
    with pytest.raises(SystemExit):
        main(["no-such-experiment"])
