"""``rigtwin sweep``: table, map, JSON summary, resume and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rigtwin.commands.sweep import main
from twin.sweep.table import read_table

GRID = ["--grid", "mass_kg=8,16", "--grid", "lash_scale=1,2", "--grid", "duration_s=0.6"]


def test_sweep_writes_the_table_and_the_map(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    out, png = tmp_path / "map.csv", tmp_path / "map.png"
    code = main(["mass-release-2", *GRID, "--metrics", "impacts,first_separation",
                 "--workers", "1", "--out", str(out), "--plot", str(png), "--json"])
    assert code == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["cases"], info["ran"], info["failed"]) == (4, 4, 0)
    t = read_table(out)
    assert list(t) == ["case", "mass_kg", "lash_scale", "duration_s", "impacts", "clunk",
                       "first_separation_t_s", "error"]
    assert t["clunk"].tolist() == [0.0, 0.0, 1.0, 1.0]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # again: refused without --force or --resume; --resume has nothing left to run
    assert main(["mass-release-2", *GRID, "--out", str(out), "--workers", "1"]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["mass-release-2", *GRID, "--metrics", "impacts,first_separation", "--out",
                 str(out), "--workers", "1", "--resume", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 4


@pytest.mark.parametrize("argv, what", [
    (["--grid", "mass_kg=1:2"], "--grid"),
    (["--grid", "mass_kg=1,2", "--metrics", "nope"], "unknown metric"),
    (["--grid", "mass_kg=1,2", "--method", "lhs"], "--samples"),
    (["--grid", "nope_kg=1,2"], "nope_kg"),
    (["--grid", "mass_kg=1,2", "--metrics", "impacts", "--plot", "m.png", "--plot-metric",
      "clunk"], "--plot-metric"),
])
def test_bad_options_are_one_line_usage_errors(tmp_path: Path, argv: list[str], what: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mass-release-2", *argv, "--out", str(tmp_path / "t.csv")]) == 2
    err = capsys.readouterr().err
    assert what in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "t.csv").exists()
