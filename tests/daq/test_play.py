"""Replay of a recording onto a virtual bus: every frame, in order, on time; rate, offsets, ids."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import can
import numpy as np
import pytest

from daq.errors import ConfigError, RecordingError
from daq.play import PlayConfig, Player, load_frames, parse_ids, play
from daq.recorder import Recorder, TestMetadata
from daq.schema import RawFrame
from emulator.rig import EmulatorConfig, RigEmulator
from rigtwin.commands import play as play_cmd

T0 = 1_700_000_000.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real recorder file of an emulated test (fed with timestamps, not in real time), plus an
    extended-id frame and an error frame."""
    path = tmp_path_factory.mktemp("replay") / "test.mcap"
    emu = RigEmulator(None, EmulatorConfig("mass-release-2", seed=2, pre_s=0.5, post_s=1.5))
    with Recorder(path, metadata=TestMetadata(test_id=4, experiment="mass-release-2")) as rec:
        for f in emu.schedule:
            rec.on_frame(can.Message(timestamp=T0 + 0.5 + f.t_s, arbitration_id=f.arbitration_id,
                                     data=f.data, is_extended_id=False, channel="vcan0"))
        rec.on_frame(can.Message(timestamp=T0 + 2.0004, arbitration_id=0x1ABCDE01,
                                 is_extended_id=True, data=b"\x01\x02\x03", channel="vcan0"))
        rec.on_frame(can.Message(timestamp=T0 + 2.0006, arbitration_id=0, is_error_frame=True,
                                 data=b"", channel="vcan0"))
    return path


def _drain(rx: can.BusABC) -> list[can.Message]:
    out = []
    while (m := rx.recv(0)) is not None:
        out.append(m)
    return out


#: A frame's timing error is measured just before ``bus.send``; the virtual bus stamps it inside
#: the send. A preemption between the two (milliseconds on a loaded machine) shifts the stamp, not
#: the schedule, so receive-time checks allow this much. A scheduler that ignores the recorded
#: spacing or loses a loop boundary is off by far more (a pass boundary is 20 ms here).
SEND_STAMP_SLACK_S = 0.01


def _key(f: RawFrame | can.Message) -> tuple[int, bool, bytes]:
    if isinstance(f, RawFrame):
        return f.arbitration_id, f.is_extended_id, f.data
    return f.arbitration_id, f.is_extended_id, bytes(f.data)


def test_replay_reproduces_every_frame_in_order_on_time(
    recording: Path, bus_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    tx, rx = bus_pair
    original = load_frames(recording)
    playable = [f for f in original if not f.is_error_frame]
    report = play(recording, tx, PlayConfig(realtime=True))
    got = _drain(rx)
    # order and content exact
    assert [_key(m) for m in got] == [_key(f) for f in playable]
    assert report.frames_sent == len(playable) and report.error_frames_skipped == 1
    # timing is measured and reported (its figures are bench/play_timing.py's, not asserted
    # here: a loaded machine delays frames by milliseconds, which no scheduler can hide)
    # (that p50 <= p99 <= max is numpy's percentile, not the player; that no frame leaves early
    # is the absolute-schedule check below)
    assert np.isfinite([report.timing_error_p50_s, report.timing_error_p99_s,
                        report.timing_error_max_s, report.timing_error_mean_s]).all()
    assert report.late_over_1ms <= report.frames_sent
    assert "p99" in report.format() and report.to_json()["timing_error_s"]["max"] >= 0
    # the schedule is absolute and never early, whatever the load: frame k leaves no sooner than
    # (t_k - t_0) after the first, so the receiver never sees the recording compressed
    rec_rel = np.array([(f.t_ns - playable[0].t_ns) / 1e9 for f in playable])
    got_rel = np.array([m.timestamp - got[0].timestamp for m in got])
    # got_rel[k] = rec_rel[k] + err_k - err_0 >= rec_rel[k] - err_0
    assert np.all(got_rel >= rec_rel - report.timing_error_max_s - SEND_STAMP_SLACK_S)
    assert report.wall_s >= rec_rel[-1]


def test_rate_two_halves_the_duration(
    recording: Path, bus_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    tx, rx = bus_pair
    report = play(recording, tx, PlayConfig(rate=2.0))
    got = _drain(rx)
    span = got[-1].timestamp - got[0].timestamp
    assert report.recording_span_s == pytest.approx(2.0006, abs=1e-3)
    # never early (absolute schedule at half the recorded spacing) ...
    assert span >= report.recording_span_s / 2 - report.timing_error_max_s - SEND_STAMP_SLACK_S
    # ... and clearly not played at rate 1: 0.25 s of slack, thousands of times the benchmark's
    # p99 timing error, so only a wrong rate fails this
    assert span < 0.75 * report.recording_span_s
    assert len(got) == report.frames_sent


def test_start_offset_duration_and_id_filters(
    recording: Path, bus_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    tx, rx = bus_pair
    frames = load_frames(recording)
    t0 = frames[0].t_ns
    cfg = PlayConfig(start_offset_s=1.2, duration_s=0.3, include_ids=frozenset({0x110, 0x300}))
    report = play(recording, tx, cfg)
    got = _drain(rx)
    want = [f for f in frames
            if 1.2e9 <= f.t_ns - t0 < 1.5e9 and f.arbitration_id in (0x110, 0x300)]
    assert [_key(m) for m in got] == [_key(f) for f in want]
    assert len(want) == 0.3 * 2000 + 0.3 * 50  # 2 kHz STRAIN and 50 Hz status in 0.3 s
    assert report.wall_s >= report.recording_span_s  # the window is played in real time
    report = play(recording, tx, PlayConfig(start_offset_s=1.9,
                                                exclude_ids=frozenset({0x110, 0x120})))
    got = _drain(rx)
    assert {m.arbitration_id for m in got} == {0x300, 0x1ABCDE01}
    assert report.frames_in_file == len(frames)


@pytest.mark.parametrize("cfg, why", [
    (PlayConfig(start_offset_s=100.0), "start offset 100 s is past the end"),
    (PlayConfig(include_ids=frozenset({0x7FF})), "select no frame"),
])
def test_a_selection_with_nothing_to_play_is_an_error(
    recording: Path, bus_pair: tuple[can.BusABC, can.BusABC], cfg: PlayConfig, why: str
) -> None:
    tx, rx = bus_pair
    with pytest.raises(ConfigError, match=why) as err:
        play(recording, tx, cfg)
    assert str(recording) in str(err.value)
    assert _drain(rx) == []


def test_loop_plays_twice_with_the_frame_spacing(
    recording: Path, bus_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    tx, rx = bus_pair
    cfg = PlayConfig(duration_s=0.1, include_ids=frozenset({0x300}), loop=True, max_loops=3,
                       realtime=True)
    report = play(recording, tx, cfg)
    got = _drain(rx)
    assert report.loops == 3 and len(got) == 3 * 5  # 5 status frames per 0.1 s
    # Absolute positions, not gaps: a delayed frame shortens the next gap, which absolute
    # scheduling is meant to do. Receive time k - receive time 0 = due_k - due_0 + err_k - err_0
    # with both errors in [0, max]: a lost or doubled pass boundary moves due_k by 20 ms.
    t = np.array([m.timestamp for m in got])
    off = (t - t[0]) - 0.02 * np.arange(len(t))
    assert np.all(off >= -report.timing_error_max_s - SEND_STAMP_SLACK_S)
    assert np.all(off <= report.timing_error_max_s + SEND_STAMP_SLACK_S)


def test_stop_from_another_thread(recording: Path, bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, _ = bus_pair
    with Player(recording, tx) as player:
        threading.Timer(0.3, player.stop).start()
        report = player.run()
    # honoured: the pass ended early, before the last frame (wall time is not bounded here)
    assert report.stopped and 0 < report.frames_sent < len(player.frames)


def test_truncated_and_corrupt_files_name_the_file(recording: Path, tmp_path: Path) -> None:
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(recording.read_bytes()[: recording.stat().st_size // 2])
    with pytest.raises(RecordingError, match=r"cut\.mcap.*recover"):
        load_frames(truncated)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(RecordingError, match=r"junk\.mcap"):
        Player(junk, None)
    with pytest.raises(RecordingError, match=r"missing\.mcap"):
        load_frames(tmp_path / "missing.mcap")


def test_bad_options() -> None:
    with pytest.raises(ConfigError, match="rate"):
        PlayConfig(rate=0)
    with pytest.raises(ConfigError, match="offset"):
        PlayConfig(start_offset_s=-1)
    with pytest.raises(ConfigError, match="bad CAN id"):
        parse_ids("110,zz")
    assert parse_ids("110, 0x120,300") == frozenset({0x110, 0x120, 0x300})


def test_cli_play(recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rx = can.Bus(interface="virtual", channel="cli-play")
    try:
        rc = play_cmd.main([str(recording), "-i", "virtual", "-c", "cli-play", "--rate", "4",
                            "--start-offset", "1.5", "--ids", "300", "--json"])
        assert rc == 0
        report = json.loads(capsys.readouterr().out)
        got = _drain(rx)
    finally:
        rx.shutdown()
    assert report["frames_sent"] == len(got) == 26  # status frames from 1.5 s to 2.0 s
    assert set(report["timing_error_s"]) == {"p50", "p99", "max", "mean"}
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 50)
    assert play_cmd.main([str(bad), "-i", "virtual", "-c", "x"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rigtwin play: error: ") and "bad.mcap" in err
