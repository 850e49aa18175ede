"""``rigtwin replay`` end to end on a sample recording: every output written and consistent."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from daq.mcapinfo import read_info
from daq.mcapio import iter_messages, read_metadata
from rigtwin.cli import main
from twin.analysis.measured import load_measured
from twin.analysis.replay import run_against_twin
from twin.analysis.testrun import TWIST_CHANNELS

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("replay")
    rec = tmp / "mass-release-2.mcap"
    shutil.copy(RECORDINGS / "mass-release-2.mcap", rec)
    assert main(["replay", str(rec), "--rrd", "--report", "--write-sim",
                 "--save-calibration", str(tmp / "gauges.toml"), "-q"]) == 0
    return rec


def test_outputs_are_written_beside_the_recording(outputs: Path) -> None:
    for suffix in (".summary.json", ".rrd", ".report.png", ".sim.mcap"):
        assert outputs.with_name(outputs.stem + suffix).stat().st_size > 1000
    assert outputs.with_name(outputs.stem + ".report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_summary_matches_a_fresh_run(outputs: Path) -> None:
    summary = json.loads(outputs.with_name(outputs.stem + ".summary.json").read_text())
    run = run_against_twin(load_measured(outputs))
    assert summary["test_id"] == run.test_id and summary["samples"] == run.t_ns.size
    assert summary["release_t_ns"] == run.release_t_ns
    for ch in TWIST_CHANNELS:
        nrmse = summary["comparison"]["channels"][ch]["nrmse"]["1.0"]
        assert run.comparison is not None
        assert nrmse == pytest.approx(run.comparison.channels[ch].nrmse["1.0"], rel=1e-12)
    assert len(summary["simulated_impacts"]) == len(run.impacts) > 0


def test_sim_copy_carries_the_twin_channels(outputs: Path) -> None:
    sim = outputs.with_name(outputs.stem + ".sim.mcap")
    src_info, info = read_info(outputs), read_info(sim)
    for topic, n in src_info.channels.items():
        assert info.channels[topic] == n
    rows: dict[str, list[dict[str, float]]] = {}
    for topic, _log, _pub, data in iter_messages(sim, ["/twin/measured", "/twin/simulated",
                                                         "/twin/residual", "/twin/gaps"]):
        rows.setdefault(topic, []).append(json.loads(data))
    n = len(rows["/twin/simulated"])
    assert n > 0 and all(len(v) == n for v in rows.values())
    for ch in TWIST_CHANNELS:
        key = f"twist_{ch}_rad"
        m = np.array([r[key] for r in rows["/twin/measured"]])
        s = np.array([r[key] for r in rows["/twin/simulated"]])
        r = np.array([r[key] for r in rows["/twin/residual"]])
        np.testing.assert_allclose(r, m - s, atol=1e-15)
    assert "rigtwin.twin" in read_metadata(sim)


def test_saved_calibration_is_reused(outputs: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    gauges = outputs.with_name("gauges.toml")
    summary = tmp_path / "s.json"
    assert main(["replay", str(outputs), "--calibration", str(gauges), "--summary", str(summary),
                 "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    first = json.loads(outputs.with_name(outputs.stem + ".summary.json").read_text())
    assert printed == json.loads(summary.read_text()) | {"replay_wall_s": printed["replay_wall_s"]}
    for ch in TWIST_CHANNELS:
        assert printed["comparison"]["channels"][ch]["nrmse"]["1.0"] == pytest.approx(
            first["comparison"]["channels"][ch]["nrmse"]["1.0"], rel=1e-6)


def test_bad_input_is_reported_without_a_traceback(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((RECORDINGS / "mass-release-2.mcap").read_bytes()[:20000])
    assert main(["replay", str(cut)]) == 1
    err = capsys.readouterr().err
    assert "cut.mcap" in err and "Traceback" not in err
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = not [ toml")
    assert main(["replay", str(RECORDINGS / "mass-release-1.mcap"), "--calibration", str(bad),
                 "--summary", str(tmp_path / "s.json")]) == 1
    err = capsys.readouterr().err
    assert "bad.toml" in err and "Traceback" not in err


def test_a_series_of_recordings_gets_one_table(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    # the shipped recordings, read where they are; --out-dir keeps their folder untouched
    recs = [str(RECORDINGS / f"{name}.mcap") for name in ("mass-release-1", "mass-release-2")]
    before = sorted(RECORDINGS.iterdir())
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    out_dir = tmp_path / "made" / "here"
    # one failed; the others are done
    assert main(["replay", *recs, str(bad), "--out-dir", str(out_dir)]) == 1
    assert sorted(RECORDINGS.iterdir()) == before
    out, err = capsys.readouterr()
    assert "bad.mcap" in err
    rows = {line.split()[0]: line.split() for line in out.splitlines()
            if line.split() and line.split()[0] in ("101", "102")}
    assert set(rows) == {"101", "102"}
    for rec in recs:
        summary = json.loads((out_dir / (Path(rec).stem + ".summary.json")).read_text())
        row = rows[summary["test_id"]]
        assert float(row[2]) == summary["setup"]["masses_kg"][0]
        assert float(row[4]) == pytest.approx(
            summary["comparison"]["first_mode"]["measured"]["mean_hz"], abs=6e-4)
    assert main(["replay", *recs, "--report", str(tmp_path / "one.png")]) == 2
    assert "single recording" in capsys.readouterr().err
