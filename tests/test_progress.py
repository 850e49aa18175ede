"""Progress of long work: the core's callbacks add up to the work done, and the commands draw a
bar only on a terminal (a real pseudo-terminal here) and never with --quiet or into a pipe."""

from __future__ import annotations

import fcntl
import os
import pty
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import can
import pytest
from tqdm import tqdm

from daq.play import PlayConfig, Player
from daq.recorder import Recorder, TestMetadata
from daq.recover import recover
from emulator.rig import PLAN_STEPS, EmulatorConfig, RigEmulator
from rigtwin.cli import main
from twin.experiments import clunk

REPO = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small real recorder file (0.3 s of an emulated test, fed with timestamps)."""
    path = tmp_path_factory.mktemp("progress") / "small.mcap"
    emu = RigEmulator(None, EmulatorConfig("mass-release-1", seed=3, pre_s=0.1, post_s=0.2))
    with Recorder(path, metadata=TestMetadata(test_id=5, experiment="mass-release-1"),
                  chunk_interval_s=0.05) as rec:
        for f in emu.schedule:
            rec.on_frame(can.Message(timestamp=T0 + f.t_s, arbitration_id=f.arbitration_id,
                                     data=f.data, is_extended_id=False, channel="vcan0"))
    return path


def test_play_progress_counts_every_frame_sent(recording: Path) -> None:
    calls: list[int] = []
    chan = f"progress-{time.perf_counter_ns()}"
    with can.Bus(interface="virtual", channel=chan) as tx, \
            Player(recording, tx, PlayConfig(rate=20.0)) as player:
        expected = player.expected_frames
        report = player.run(progress=calls.append)
    assert expected == report.frames_in_file == report.frames_sent > 0
    assert sum(calls) == report.frames_sent and min(calls) > 0
    # a filter makes the count unknown up front: the bar is then a counter with a rate
    with can.Bus(interface="virtual", channel=chan) as tx:
        assert Player(recording, tx, PlayConfig(include_ids=frozenset({0x110}))
                      ).expected_frames is None


def test_recover_progress_is_the_bytes_read(recording: Path, tmp_path: Path) -> None:
    calls: list[int] = []
    recover(recording, tmp_path / "whole.mcap", progress=calls.append)
    assert sum(calls) == recording.stat().st_size and min(calls) > 0
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[: recording.stat().st_size * 2 // 3])
    calls.clear()
    recover(cut, tmp_path / "from-cut.mcap", progress=calls.append)
    assert sum(calls) == cut.stat().st_size


def test_clunk_progress_counts_hold_steps_per_window() -> None:
    calls: list[int] = []
    result = clunk.run("baseline", duration_s=0.12, progress=calls.append)
    steps = round(0.12 / 2e-4)
    assert calls == [500, steps - 500]  # window_s 0.1 s of 0.2 ms hold steps, then the rest
    assert result.sim.t_s[-1] == pytest.approx(0.12)


def test_emulator_plan_reports_its_steps_also_from_the_cache(tmp_path: Path) -> None:
    cfg = EmulatorConfig("mass-release-1", seed=4, pre_s=0.05, post_s=0.1, cache_dir=tmp_path)
    fresh: list[int] = []
    plan = RigEmulator(None, cfg).plan(progress=fresh.append)
    cached: list[int] = []
    again = RigEmulator(None, cfg).plan(progress=cached.append)
    assert fresh == [1] * PLAN_STEPS and cached == [PLAN_STEPS]
    assert again == plan and len(plan) > 0


# -- the bar itself -------------------------------------------------------------------------------


def _under_pty(args: list[str]) -> tuple[int, str]:
    """Run ``python -m rigtwin ARGS`` with stderr on a pseudo-terminal (100 columns); its exit
    code and everything written to the terminal."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "rigtwin", *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=slave, env=env, cwd=REPO)
    os.close(slave)
    out = bytearray()
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 60)
            if not ready:
                break
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            out += data
    finally:
        os.close(master)
        code = proc.wait(timeout=60)
    return code, out.decode(errors="replace")


def test_a_bar_is_drawn_on_a_terminal(recording: Path, tmp_path: Path) -> None:
    code, text = _under_pty(["recover", str(recording), str(tmp_path / "a.mcap")])
    assert code == 0, text
    size = tqdm.format_sizeof(recording.stat().st_size)
    assert "recover: 100%|" in text  # tqdm's finished bar, named after the command
    assert f"| {size}/{size} [" in text  # every byte of the input, of its size


def test_quiet_draws_nothing_on_a_terminal(recording: Path, tmp_path: Path) -> None:
    code, text = _under_pty(["recover", "-q", str(recording), str(tmp_path / "b.mcap")])
    assert code == 0 and text == ""


def test_no_bar_when_stderr_is_not_a_terminal(recording: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["recover", str(recording), str(tmp_path / "c.mcap")]) == 0
    out, err = capsys.readouterr()
    assert err == "" and "recover" not in err
    assert out.strip()  # the summary line is still printed
