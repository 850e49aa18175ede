"""The README's main job, `rigtwin demo`, end to end on the virtual bus."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from daq.mcapinfo import read_info
from daq.mcapio import iter_events
from rigtwin.commands import demo


@pytest.mark.slow
def test_demo_records_a_triggered_test_and_writes_the_dashboard_and_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert demo.main(["-o", str(tmp_path), "--pre", "0.5", "--post", "2.5"]) == 0
    out = capsys.readouterr().out
    (rec,) = tmp_path.glob("demo-*.mcap")
    summary = json.loads(rec.with_name(rec.stem + ".summary.json").read_text())
    rrd = rec.with_name(rec.stem + ".rrd")
    png = rec.with_name(rec.stem + ".report.png")
    for path in (rec, rrd, png):
        assert str(path) in out and path.stat().st_size > 10_000
    assert f"rerun {rrd}" in out

    info = read_info(rec)
    assert info.dropped_total == 0
    triggers = [e for e in iter_events(rec) if e.kind == "trigger"]
    assert len(triggers) == 1
    assert summary["recorder"]["trigger_t_ns"] == triggers[0].t_ns
    # the refined release is the release the emulator made, to well within a status period
    assert abs(summary["release_t_ns"] - summary["recorder"]["release_t_ns"]) <= 2_000_000

    assert summary["setup"]["masses_kg"] == [20.0, 20.0]
    first = summary["comparison"]["first_mode"]
    assert first["model_hz"] == pytest.approx(1.44, rel=0.02)
    # The emulator's own rig (seed 7) re-enters the lash on every cycle at 20 kg: the per-cycle
    # analysis must then flag its cycles, not report a first mode; where it reports one, it is
    # close to the model's (a seeded rig, up to 2.5 sigma per parameter, with friction).
    measured = first["measured"]
    if measured["mean_hz"] is None:
        assert measured["cycle_in_lash"] and all(measured["cycle_in_lash"])
    else:
        assert measured["mean_hz"] == pytest.approx(first["model_hz"], rel=0.08)
    assert {i["element"] for i in summary["simulated_impacts"]} == {"parking_pawl", "final_drive"}
    counts = summary["comparison"]["lash"]["measured"]["count"]
    assert counts["parking_pawl"] > 0 and counts["final_drive"] > 0
    for ch in summary["calibration"]["channels"].values():
        assert ch["gain_mv_per_rad"] > 0
