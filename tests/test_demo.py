"""The README's main job, `rigtwin demo`, end to end on the virtual bus."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from daq.mcapio import iter_events, read_info
from rigtwin.commands import demo


@pytest.mark.slow
def test_demo_records_a_triggered_test_and_runs_the_twin(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert demo.main(["-o", str(tmp_path), "--pre", "0.5", "--post", "2.5"]) == 0
    out = capsys.readouterr().out
    (rec,) = tmp_path.glob("demo-*.mcap")
    summary = json.loads(rec.with_suffix(".summary.json").read_text())
    assert str(rec) in out

    info = read_info(rec)
    assert info.dropped_total == 0
    triggers = [e for e in iter_events(rec) if e.kind == "trigger"]
    assert len(triggers) == 1
    assert summary["recorder"]["trigger_t_ns"] == triggers[0].t_ns
    # the trigger is the release the emulator made, to within one status period (20 ms)
    assert abs(triggers[0].t_ns - summary["recorder"]["release_t_ns"]) <= 20_000_000

    twin = summary["twin"]
    assert twin["masses_kg"] == [20.0, 20.0]
    assert twin["model_first_mode_hz"] == pytest.approx(1.44, rel=0.02)
    elements = {i["element"] for i in twin["simulated_impacts"]}
    assert elements == {"parking_pawl", "final_drive"}
    for figures in twin["channels"].values():
        # the hidden plant is a perturbed rig with friction: close to the model, not equal
        assert figures["measured_first_mode_hz"] == pytest.approx(
            figures["simulated_first_mode_hz"], rel=0.15)
        assert figures["gauge_gain_mV_per_rad"] > 0

    with np.load(rec.with_suffix(".sim.npz")) as sim:
        assert sim["theta_rad"].shape == (10, sim["t_s"].size)
