"""Emulator -> virtual bus -> recorder: every frame recorded, values as sent, trigger on time,
faults counted; then the recording replayed reproduces the emulator's frames."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from daq.mcapinfo import read_info
from daq.mcapio import iter_events, iter_raw, iter_samples, read_test_metadata
from daq.play import PlayConfig, enter_realtime, leave_realtime, play
from daq.recorder import Recorder, RecordingSummary, TestMetadata, record_bus
from daq.schema import DEFAULT_DBC
from daq.trigger import TriggerConfig
from emulator.rig import (
    FAULT_KINDS,
    EmulatorConfig,
    EmulatorReport,
    RigEmulator,
    sample_rate_overrides,
)
from rigtwin.commands import emulate as emulate_cmd

DB = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
PRE, POST = 0.5, 1.5
SAMPLE_S = 1 / 2000


@dataclass(frozen=True)
class Run:
    emulator: RigEmulator
    report: EmulatorReport
    summary: RecordingSummary
    path: Path


def _bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel)


def _record_once(path: Path, config: EmulatorConfig, trigger: TriggerConfig,
                 channel: str, force: bool = False) -> Run:
    rx, tx = _bus(channel), _bus(channel)
    try:
        with RigEmulator(tx, config) as emu:
            _ = emu.schedule  # simulate before the clock starts
            meta = TestMetadata(test_id=config.test_id, experiment=config.experiment,
                                mass_left_kg=emu.test.mass_left_kg,
                                mass_right_kg=emu.test.mass_right_kg)
            with Recorder(path, metadata=meta, trigger=trigger, channel=channel,
                          force=force) as rec:
                emu.start()
                old_policy = enter_realtime()  # see rigtwin emulate --record --realtime
                try:
                    summary = record_bus(rx, rec, duration_s=PRE + POST + 0.5,
                                         handle_signals=False)
                finally:
                    if old_policy is not None:
                        leave_realtime(old_policy)
            report = emu.wait(timeout=30)
    finally:
        rx.shutdown()
        tx.shutdown()
    return Run(emu, report, summary, path)


def _record(path: Path, config: EmulatorConfig, trigger: TriggerConfig, channel: str) -> Run:
    """Record an emulated test; repeated (at most twice) only when the emulator reports that it
    stalled for over half a counter wrap on this shared machine, because then the recorder
    rightly counts lost wraps and the run is no ground truth."""
    for attempt in range(3):
        run = _record_once(path, config, trigger, channel, force=attempt > 0)  # a retry replaces
        if not run.report.stalled:
            break
    assert not run.report.stalled
    return run


@pytest.fixture(scope="module")
def continuous(tmp_path_factory: pytest.TempPathFactory) -> Run:
    cfg = EmulatorConfig("mass-release-2", seed=21, pre_s=PRE, post_s=POST, faults=FAULT_KINDS,
                         test_id=77, realtime=True)
    trig = TriggerConfig(source="any", pre_s=0.3, post_s=1.0, mode="continuous")
    return _record(tmp_path_factory.mktemp("e2e") / "cont.mcap", cfg, trig, "e2e-cont")


@pytest.fixture(scope="module")
def single(tmp_path_factory: pytest.TempPathFactory) -> Run:
    cfg = EmulatorConfig("mass-release-1", seed=22, pre_s=PRE, post_s=POST, realtime=True)
    trig = TriggerConfig(source="release", pre_s=0.3, post_s=1.0, mode="single", max_triggers=1)
    return _record(tmp_path_factory.mktemp("e2e") / "single.mcap", cfg, trig, "e2e-single")


def test_every_frame_is_recorded_raw_in_order(continuous: Run) -> None:
    sent = [(f.frame.arbitration_id, f.frame.data) for f in continuous.report.frames]
    raw = [(f.arbitration_id, f.data) for f in iter_raw(continuous.path)]
    assert continuous.report.completed
    assert raw == sent
    assert continuous.summary.frames == len(sent)


def test_decoded_values_equal_what_was_sent(continuous: Run) -> None:
    emu = continuous.emulator
    for name in ("STRAIN", "ACCEL"):
        msg = DB.get_message_by_name(name)
        truth = emu.sensor_values[name]
        sent = [f.frame for f in continuous.report.frames
                if f.frame.message == name and len(f.frame.data) == msg.length]  # fmt: skip
        idx = np.searchsorted(truth["t_s"], [f.t_s for f in sent])
        decoded = list(iter_samples(continuous.path, [name]))
        assert len(decoded) == len(sent)
        for sig in msg.signals:
            if sig.name == "counter":
                continue
            got = np.array([d.values[sig.name] for d in decoded], dtype=float)
            np.testing.assert_allclose(got, truth[sig.name][idx], atol=sig.scale / 2 + 1e-9,
                                       rtol=0, err_msg=f"{name}.{sig.name}")


def test_trigger_within_one_sample_of_the_release(continuous: Run) -> None:
    (t_trig,) = continuous.summary.trigger_times_ns
    assert abs(t_trig - continuous.report.release_t_ns) <= SAMPLE_S * 1e9
    kinds = [e.kind for e in iter_events(continuous.path)]
    assert "trigger" in kinds and "release" in kinds


def test_injected_faults_are_all_counted(continuous: Run) -> None:
    s, r = continuous.summary, continuous.report
    assert s.dropped == {**dict.fromkeys(s.dropped, 0), **r.expected_dropped()}
    # the ACCEL counter jump on time is a reset, not 17 drops; nothing else is an anomaly
    assert s.counters == {"dropped": r.expected_dropped(),
                          "counter_resets": r.expected_resets()}
    assert s.unknown_frames == sum(f.expected_unknown for f in r.faults) == 20
    assert s.bad_length_frames == sum(f.expected_bad_length for f in r.faults) == 1
    gaps = [e for e in iter_events(continuous.path) if e.kind == "gap"]
    assert {e.source for e in gaps} >= {"STRAIN", "ACCEL"}


def test_single_trigger_keeps_the_pre_and_post_time(single: Run) -> None:
    (t_trig,) = single.summary.trigger_times_ns
    assert abs(t_trig - single.report.release_t_ns) <= SAMPLE_S * 1e9
    raw = list(iter_raw(single.path))
    first, last = raw[0].t_ns, raw[-1].t_ns
    assert t_trig - first >= 0.3e9 - SAMPLE_S * 1e9  # pre-trigger >= the configured time
    assert last - t_trig >= 1.0e9 - SAMPLE_S * 1e9
    sent = [(f.frame.arbitration_id, f.frame.data) for f in single.report.frames]
    got = [(f.arbitration_id, f.data) for f in raw]
    start = sent.index(got[0])
    # every frame the emulator sent inside the recorded window is there, in order
    assert got == sent[start : start + len(got)]
    first_sent = single.report.frames[start]
    assert (single.report.release_t_ns - first_sent.t_ns) / 1e9 >= 0.3 - 2 * SAMPLE_S


def test_replay_of_the_recording_reproduces_the_test(
    single: Run, bus_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    tx, rx = bus_pair
    report = play(single.path, tx, PlayConfig(realtime=True))
    got = []
    while (m := rx.recv(0)) is not None:
        got.append(m)
    raw = list(iter_raw(single.path))
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (f.arbitration_id, f.data) for f in raw
    ]
    assert report.frames_sent == len(raw)  # timing itself is checked in test_replay


def test_reduced_rate_with_matching_sample_rate_override(tmp_path: Path) -> None:
    """rate_scale 0.5 on the wire + the recorder's --sample-rate override: nothing counted as
    lost, sample times on the slowed grid, trigger on the release."""
    cfg = EmulatorConfig("mass-release-1", seed=23, pre_s=0.2, post_s=0.3, rate_scale=0.5,
                         realtime=True)
    rates = sample_rate_overrides(0.5)
    rx, tx = _bus("e2e-slow"), _bus("e2e-slow")
    try:
        with RigEmulator(tx, cfg) as emu:
            _ = emu.schedule
            with Recorder(tmp_path / "slow.mcap", sample_rates_hz=rates,
                          trigger=TriggerConfig(mode="continuous", pre_s=0.1, post_s=0.2)) as rec:
                emu.start()
                summary = record_bus(rx, rec, duration_s=1.3, handle_signals=False)
            report = emu.wait(timeout=10)
    finally:
        rx.shutdown()
        tx.shutdown()
    assert summary.frames == len(report.frames) and summary.dropped_total == 0
    (t_trig,) = summary.trigger_times_ns
    assert abs(t_trig - report.release_t_ns) <= 2 * SAMPLE_S * 1e9  # one slowed sample
    t = np.array([s.t_ns for s in iter_samples(tmp_path / "slow.mcap", ["STRAIN"])])
    # the codec's time base follows the override (without it: 0.5 ms spacing, and gaps)
    assert np.median(np.diff(t)) == pytest.approx(1e9 / rates["STRAIN"], rel=1e-3)


def test_cli_emulate_record(tmp_path: Path) -> None:
    out = tmp_path / "cli.mcap"
    rc = emulate_cmd.main(["-i", "virtual", "-c", "e2e-cli", "--experiment", "mass-release-1",
                           "--seed", "24", "--pre", "0.4", "--post", "0.6", "--record", str(out),
                           "--record-pre", "0.2", "--test-id", "9", "--realtime"])  # fmt: skip
    assert rc == 0
    info = read_info(out)
    assert info.dropped_total == 0
    assert read_test_metadata(out)["test_id"] == "9"
    raw = list(iter_raw(out))
    (trig,) = [e.t_ns for e in iter_events(out) if e.kind == "trigger"]
    assert trig - raw[0].t_ns >= 0.2e9 - SAMPLE_S * 1e9
    assert raw[-1].t_ns - trig >= 0.6e9 - 2 * SAMPLE_S * 1e9


def test_cli_emulate_rocking_defaults_record_what_the_replay_needs(tmp_path: Path) -> None:
    """Default times of a rocking test: the stream and the file hold the whole rocking and the
    rest before the hands go on, so the replay can fit the hands (3 cycles at 1.2 Hz)."""
    from twin.analysis.measured import load_measured
    from twin.analysis.replay import run_against_twin

    out = tmp_path / "rocking.mcap"
    rc = emulate_cmd.main(["-i", "virtual", "-c", "e2e-rocking", "--experiment", "rocking",
                           "--seed", "5", "--post", "1.5", "--record", str(out), "--realtime"])
    assert rc == 0
    raw = list(iter_raw(out))
    (trig,) = [e.t_ns for e in iter_events(out) if e.kind == "trigger"]
    assert trig - raw[0].t_ns >= 2.9e9  # 2.5 s of rocking and 0.5 s of rest, less a sample
    fit = run_against_twin(load_measured(out)).setup["rocking"]
    # the whole rocking span is there (2.5 s); the hump count may miss the first, small hump of
    # the emulator's own lightly damped rig, whose response builds up (issue 14)
    assert fit["rock_cycles"] / fit["rock_frequency_hz"] == pytest.approx(2.5, rel=0.03)
    assert fit["rock_cycles"] in (2, 3)
