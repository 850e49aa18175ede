"""``rigtwin live`` on python-can's virtual bus with the rig emulator, and the recorder listeners.

The references: the recording itself (read back with daq.mcapio), an offline OnlineTwin run
over that file, and the emulator's own plan.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from can.interfaces import virtual

from daq.codec import CodecEvent, DecodedSample
from daq.mcapio import iter_events, iter_samples
from daq.recorder import Recorder, record_bus
from daq.trigger import TriggerConfig
from emulator.rig import EmulatorConfig, RigEmulator, sample_rate_overrides
from rigtwin.commands import live
from twin.analysis.testrun import TWIST_CHANNELS
from twin.live.online import OnlineConfig, OnlineTwin, replay_online
from twin.powertrain.models import get_model

SCALE = 0.25  # 1000 frames/s: room for emulator, recorder, twin and dashboard on a busy host


def _emulate_when_listening(bus: can.BusABC, channel: str, config: EmulatorConfig
                            ) -> RigEmulator:
    emu = RigEmulator(bus, config)
    _ = emu.schedule

    def go() -> None:  # a virtual bus only delivers to buses open at send time
        deadline = time.monotonic() + 60
        while len(virtual.channels.get(channel, [])) < 2 and time.monotonic() < deadline:
            time.sleep(0.005)
        emu.start()

    threading.Thread(target=go, daemon=True).start()
    return emu


# ------------------------------------------------------------------------- listeners
def _drive(rec: Recorder, channel: str, config: EmulatorConfig) -> None:
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as rx, \
            can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as tx:
        emu = _emulate_when_listening(tx, channel, config)
        stop = threading.Event()
        timer = threading.Timer(30.0, stop.set)
        timer.start()
        try:
            record_bus(rx, rec, stop=stop, handle_signals=False)
        finally:
            timer.cancel()
            emu.close()


def test_listener_sees_every_sample_and_the_trigger(tmp_path: Path) -> None:
    channel = f"live-listen-{os.getpid()}"
    cfg = EmulatorConfig(experiment="mass-release-1", seed=5, pre_s=0.3, post_s=0.2,
                         rate_scale=SCALE)
    seen: list[DecodedSample | CodecEvent] = []
    rec = Recorder(tmp_path / "l.mcap", trigger=TriggerConfig(pre_s=0.4, post_s=0.4,
                                                              max_triggers=1),
                   sample_rates_hz=sample_rate_overrides(SCALE), listeners=[seen.append])
    _drive(rec, channel, cfg)
    samples = [s for s in seen if isinstance(s, DecodedSample)]
    events = [e for e in seen if isinstance(e, CodecEvent)]
    # the listener saw the pre-trigger time the single-mode file never kept, and all of the file
    in_file = [(s.message, s.t_ns, s.values) for s in iter_samples(rec.path)]
    got = {(s.message, s.t_ns): s.values for s in samples}
    assert all(got[(m, t)] == v for m, t, v in in_file)
    assert len(samples) == rec.close().decoded > len(in_file)
    trig = [e for e in events if e.kind == "trigger"]
    assert len(trig) == 1
    assert trig[0].t_ns == next(e.t_ns for e in iter_events(rec.path) if e.kind == "trigger")
    assert rec.listener_errors == 0


def test_failing_listener_costs_no_frames(tmp_path: Path) -> None:
    calls: list[int] = []

    def broken(item: Any) -> None:
        calls.append(1)
        raise RuntimeError("consumer bug")

    ok: list[Any] = []
    path = tmp_path / "f.mcap"
    with Recorder(path, listeners=[broken]) as rec:
        rec.add_listener(ok.append)
        for i in range(20):
            data = bytes([0, 0, 0, 0, 0, 0, i % 256, 0])
            rec.on_frame(can.Message(timestamp=1.7e9 + i * 5e-4, arbitration_id=0x110,
                                     data=data, is_extended_id=False))
        rec.remove_listener(ok.append)
        n_ok = len(ok)
        rec.on_frame(can.Message(timestamp=1.7e9 + 1.0, arbitration_id=0x110,
                                 data=bytes(8), is_extended_id=False))
        assert len(ok) == n_ok  # removed
    summary = rec.close()
    assert summary.frames == summary.frames_written == 21
    assert rec.listener_errors == len(calls) > 20
    notes = [e for e in iter_events(path) if e.kind == "note" and "consumer bug" in e.detail]
    assert len(notes) == 1  # noted once, not per frame
    assert sum(1 for s in ok if isinstance(s, DecodedSample)) == 20


# ------------------------------------------------------------------------- rigtwin live
def _run_live(tmp_path: Path, channel: str, config: EmulatorConfig, extra: list[str],
              pre: list[str] | None = None) -> tuple[int, dict[str, Any], Any]:
    rates = sample_rate_overrides(SCALE)
    argv = ["-i", "virtual", "-c", channel, "-o", str(tmp_path / "live.mcap"),
            *(["--pre", "1.0"] if pre is None else pre),
            "--post", "1.6", "--max-triggers", "1", "--duration", "30",
            "--sim-out", str(tmp_path / "sim.npz"),
            "--summary-json", str(tmp_path / "summary.json"), "-q", *extra,
            *(a for k, v in rates.items() for a in ("--sample-rate", f"{k}={v:g}"))]
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                 preserve_timestamps=True) as tx:
        emu = _emulate_when_listening(tx, channel, config)
        try:
            code = live.main(argv)
        finally:
            emu.close()
    return code, json.loads((tmp_path / "summary.json").read_text()), np.load(
        tmp_path / "sim.npz")


@pytest.mark.parametrize(("dashboard", "twin_in"),
                         [(False, "process"), (True, "process"), (True, "thread")],
                         ids=["twin", "twin+rrd", "twin+rrd-thread"])
def test_live_on_the_virtual_bus_with_the_emulator(tmp_path: Path, dashboard: bool,
                                                   twin_in: str,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    extra: list[str] = ["--twin-in", twin_in]
    if dashboard:
        pytest.importorskip("twin.views.dashboard")
        monkeypatch.delenv("DISPLAY", raising=False)  # file sink only, no viewer window
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        extra += ["--rrd", str(tmp_path / "live.rrd")]
    channel = f"live-cli-{os.getpid()}-{int(dashboard)}-{twin_in}"
    cfg = EmulatorConfig(experiment="mass-release-2", seed=9, pre_s=0.45, post_s=0.5,
                         rate_scale=SCALE)
    code, summary, sim = _run_live(tmp_path, channel, cfg, extra)
    out = capsys.readouterr().out
    assert code == 0, out
    assert summary["time_scale"] == pytest.approx(SCALE) and summary["twin_in"] == twin_in
    (test,) = summary["tests"]
    assert test["refined_by"] == "accel onset" and test["masses_kg"] == [20.0, 20.0]
    assert test["experiment"] == "mass-release-2" and test["rocking"] is None  # auto, by status
    # every STRAIN sample the recording holds after the trigger has a simulated partner
    rec = tmp_path / "live.mcap"
    trigger = next(e.t_ns for e in iter_events(rec) if e.kind == "trigger")
    strain_t = np.array([s.t_ns for s in iter_samples(rec, ["STRAIN"])])
    after = strain_t[strain_t > trigger]
    assert after.size > 300
    sim_t = sim["t_ns"][sim["simulated"]]
    assert np.isin(after, sim_t).all()
    assert summary["simulated_samples"] == sim_t.size
    # the live simulation is what the same twin computes offline from the file
    offline = replay_online(rec, OnlineTwin(config=OnlineConfig(
        time_scale=SCALE, duration_s=1.0)))
    assert offline.release is not None and offline.release.t_ns == test["release_t_ns"]
    common, i_live, i_off = np.intersect1d(sim_t, offline.t_ns[offline.simulated],
                                           return_indices=True)
    assert common.size >= after.size
    for ch in TWIST_CHANNELS:
        a = sim[f"simulated_rad_{ch}"][sim["simulated"]][i_live]
        b = offline.simulated_rad[ch][offline.simulated][i_off]
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b)), ch
    # the lag is measured for every simulated sample, and reported
    lag = summary["lag"]
    assert lag["samples"] == sim_t.size == sim["lag_ms"].size
    assert 0 < lag["p50_ms"] <= lag["p99_ms"] <= lag["max_ms"]
    assert lag["p99_ms"] == pytest.approx(np.percentile(sim["lag_ms"], 99))
    assert "p99" in out and "twin thread" in out
    if dashboard:
        from tests.twin.views.test_dashboard import read_rrd

        series, _static, events = read_rrd(tmp_path / "live.rrd")
        for ch in TWIST_CHANNELS:
            np.testing.assert_array_equal(series[f"/simulated/{ch}"].recorded_ns, sim_t)
            np.testing.assert_allclose(series[f"/simulated/{ch}"].values,
                                       sim[f"simulated_rad_{ch}"][sim["simulated"]])
        assert any(text.startswith("release") for _t, text in events)


def test_live_rocking_test_starts_the_twin_from_the_rocked_state(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str], identified: Path) -> None:
    """Experiment III live: hand torque fitted at the hands-off, free response followed, the
    hands-on phase simulated back in time on the dashboard. The rig is the shipped
    recordings' (emulator seed 1) and the twin its own, identified from its experiment I
    (``--params``): with the shipped values, one low mode where the rig has two, no start
    follows it."""
    pytest.importorskip("twin.views.dashboard")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    channel = f"live-cli-rocking-{os.getpid()}"
    cfg = EmulatorConfig(experiment="rocking", seed=1, pre_s=2.8, post_s=0.6,
                         rate_scale=SCALE)
    rrd = tmp_path / "live.rrd"
    # the default --pre of a rocking test (6 test s) keeps the rocking and the rest before it
    code, summary, sim = _run_live(tmp_path, channel, cfg,
                                   ["--experiment", "rocking", "--rrd", str(rrd),
                                    "--params", str(identified)], pre=[])
    out = capsys.readouterr().out
    assert code == 0, out
    (test,) = summary["tests"]
    fit = test["rocking"]
    assert fit["rock_cycles"] == 3 and fit["rock_frequency_hz"] == pytest.approx(1.2, rel=0.03)
    assert "rocking: 3 cycles" in out
    m = sim["simulated"]
    assert m.sum() > 300
    # the free response after the hands-off is followed: 0.09-0.10 over this window with
    # the identified twin, 0.34-0.44 with the shipped values (0.044-0.046 and 0.13-0.17 over
    # 1 s in the replay of the shipped rocking)
    for ch in TWIST_CHANNELS:
        meas, simulated = sim[f"measured_rad_{ch}"][m], sim[f"simulated_rad_{ch}"][m]
        nrmse = np.sqrt(np.mean((simulated - meas) ** 2)) / np.ptp(meas)
        assert nrmse < 0.12, (ch, nrmse)
    # the same fit and simulation as the twin run over the recorded file
    twin = OnlineTwin(get_model("rig", identified),
                      config=OnlineConfig(experiment="rocking", time_scale=SCALE,
                                          duration_s=1.0))
    offline = replay_online(tmp_path / "live.mcap", twin)
    assert twin.tests[0].rocking is not None
    assert twin.tests[0].rocking["hand_torque_nm"] == pytest.approx(fit["hand_torque_nm"],
                                                                    rel=1e-3)
    common, i_live, i_off = np.intersect1d(sim["t_ns"][m], offline.t_ns[offline.simulated],
                                           return_indices=True)
    assert common.size > 300
    for ch in TWIST_CHANNELS:
        a = sim[f"simulated_rad_{ch}"][m][i_live]
        b = offline.simulated_rad[ch][offline.simulated][i_off]
        assert np.max(np.abs(a - b)) <= 0.01 * np.ptp(b), ch
    # the dashboard holds the rocking phase simulated back to the hands-on, then the rest
    bf_t = sim["backfill_t_ns"]
    assert summary["backfilled_samples"] == bf_t.size > 1000 and bf_t[-1] < test["release_t_ns"]
    assert "rocking samples simulated back to the hands-on" in out
    from tests.twin.views.test_dashboard import read_rrd

    series, _static, _events = read_rrd(rrd)
    for ch in TWIST_CHANNELS:
        got = series[f"/simulated/{ch}"]
        np.testing.assert_array_equal(got.recorded_ns, np.concatenate((bf_t, sim["t_ns"][m])))
        np.testing.assert_allclose(got.values[:bf_t.size], sim[f"backfill_simulated_rad_{ch}"])


def test_live_bad_options_are_named(capsys: pytest.CaptureFixture[str]) -> None:
    # refused by argparse now (exit 2); tests/test_cli_values.py covers every option
    for option, value in (("--duration", "0"), ("--time-scale", "-1")):
        with pytest.raises(SystemExit) as exc:
            live.main(["-i", "virtual", "-c", "x", option, value])
        assert exc.value.code == 2
        assert f"argument {option}: must be in" in capsys.readouterr().err


def _failing_setup() -> Any:
    from twin.errors import ParameterError

    raise ParameterError("sensors.toml: key 'gain_mv_per_rad' missing")


def test_twin_process_reports_a_failed_setup() -> None:
    from twin.errors import ExperimentError
    from twin.live.process import OnlineProcess

    proc = OnlineProcess(_failing_setup, ready_timeout_s=60)
    with pytest.raises(ExperimentError, match=r"ParameterError: sensors\.toml: key"):
        proc.start()
    assert proc.close() is None and proc.close() is None


def test_twin_process_sends_samples_and_events_unchanged() -> None:
    """The compact batches (tuples plus signal-name tables) unpack to the very items put."""
    import itertools
    import pickle
    import queue

    from twin.live.process import OnlineProcess, _unpack

    rec = Path(__file__).resolve().parents[1] / "recordings" / "mass-release-1.mcap"
    items: list[Any] = list(itertools.islice(
        iter_samples(rec, ["STRAIN", "ACCEL", "RIG_STATUS"]), 1500))
    assert {s.message for s in items} == {"STRAIN", "ACCEL", "RIG_STATUS"}
    items.insert(700, CodecEvent(items[700].t_ns, "release", "RIG_STATUS.magnet_left", "x"))
    proc = OnlineProcess(_failing_setup, flush_s=1e9)  # never started: nothing leaves
    for it in items:
        proc.put(it)
    batches = []
    while True:  # full batches (1024 items) went to the queue, the rest is still held
        try:
            batches.append(proc._inbox.get(timeout=2.0))
        except queue.Empty:
            break
    batches.append((proc._new, proc._buf))
    assert len(batches) == 2 and not batches[1][0]  # the names went once, with the first
    schemas: dict[int, Any] = {}
    got = [x for b in batches for x in _unpack(pickle.loads(pickle.dumps(b)), schemas)]
    assert got == items
    assert proc.close() is None


def test_a_rocking_test_recorded_too_short_is_warned_about() -> None:
    from twin.live.online import ReleaseInfo

    info = ReleaseInfo(5, 5, "release", "accel onset", 0.0, 0.0, 0.6, "status", {},
                       {"hands_on_t_s": -2.5}, "rocking")
    (warning,) = live._short_rocking_records([info], pre_s=1.0, scale=1.0)
    assert "keeps 1 s before the hands-off" in warning and "2.6 s before it" in warning
    assert live._short_rocking_records([info], pre_s=6.0, scale=1.0) == []
    # a slowed emulator (a quarter of the rate) takes four times as long on the wire
    assert live._short_rocking_records([info], pre_s=6.0, scale=0.25) != []
