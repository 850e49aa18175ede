"""``rigtwin info``: counts, duration, drops and trigger match what was recorded."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from daq.recorder import Recorder, TestMetadata
from daq.trigger import TriggerConfig
from rigtwin.commands import info as info_cmd

MakeFrame = Callable[..., can.Message]


def test_info_reports_counts_drops_trigger(make_frame: MakeFrame, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "i.mcap"
    t0 = 1_700_000_300.0
    cfg = TriggerConfig(source="release", mode="continuous", post_s=0.5)
    with Recorder(path, trigger=cfg, metadata=TestMetadata(test_id=5, operator="lee")) as rec:
        k = 0
        for i in range(4000):  # 2 s at 2 kHz, 3 ACCEL frames lost, release at 1.0 s
            t = t0 + i / 2000
            if i not in (1000, 1001, 1002):
                rec.on_frame(make_frame("ACCEL", t, i))
            if i % 40 == 0:
                rec.on_frame(make_frame("RIG_STATUS", t + 1e-4, k, magnet_left=int(i < 2000)))
                k += 1
        rec.on_frame(can.Message(timestamp=t0 + 2.0, arbitration_id=0x42, data=b"",
                                 is_extended_id=False))
    summary = rec.close()
    assert info_cmd.main([str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["frames"] == 3997 + 100 + 1 == summary.frames
    assert d["channels"]["/signals/ACCEL"] == 3997
    assert d["channels"]["/signals/RIG_STATUS"] == 100
    assert d["dropped"] == {"ACCEL": 3} and d["dropped_total"] == 3
    assert d["trigger_times_ns"] == list(summary.trigger_times_ns)
    assert d["trigger_times_ns"][0] == round((t0 + 1.0 + 1e-4) * 1e9)
    assert abs(d["duration_s"] - 2.0) < 1e-6
    assert d["event_counts"]["unknown_id"] == 1 and d["event_counts"]["release"] == 1
    assert d["metadata"]["rigtwin.test"]["operator"] == "lee"
    assert sorted(d["attachments"]) == ["rig.dbc", "test-config.json"]
    assert info_cmd.main([str(path)]) == 0
    text = capsys.readouterr().out
    assert "dropped:   3 (ACCEL 3)" in text and "/signals/STRAIN" in text
    assert "trigger:   " + str(d["trigger_times_ns"][0]) in text


def test_info_on_a_bad_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n garbage")
    assert info_cmd.main([str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rigtwin info: error:") and "x.mcap" in err and "recover" in err
