"""Crash safety: kill -9 of ``rigtwin record`` then ``rigtwin recover``; corrupt files."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from daq import mcapinfo, mcapio
from daq.errors import RecordingError
from daq.recorder import Recorder
from daq.recover import recover
from rigtwin.commands import recover as recover_cmd

MakeFrame = Callable[..., can.Message]
REPO = Path(__file__).resolve().parents[2]
HELPER = Path(__file__).with_name("feed_and_record.py")
RATE_HZ = 1000


def _index(counter: int, axle_left_mV: float) -> int:
    return round(axle_left_mV * 1000) * 256 + counter


@pytest.mark.parametrize(("attempt", "layout"), [
    (0, "per-sample"), (1, "per-sample"), (2, "per-sample"), (0, "batched"), (1, "batched")])
def test_kill_9_then_recover_keeps_everything_older_than_1s(
    tmp_path: Path, vchannel: str, attempt: int, layout: str
) -> None:
    out = tmp_path / "crash.mcap"
    proc = subprocess.Popen(
        [sys.executable, str(HELPER), vchannel, str(RATE_HZ), "--", "-o", str(out),
         "--sample-rate", f"STRAIN={RATE_HZ}", "--layout", layout, "-q"],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert out.exists(), "recorder never started"
        time.sleep(1.8 + random.Random(attempt).uniform(0, 0.7))
        killed_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(RecordingError, match="truncated"):
        mcapinfo.read_info(out)
    fixed = tmp_path / "fixed.mcap"
    assert recover_cmd.main([str(out), str(fixed)]) == 0
    raw = list(mcapio.iter_raw(fixed))
    samples = list(mcapio.iter_samples(fixed, ["STRAIN"]))
    assert raw, "nothing recovered"
    idx = [_index(f.data[6], int.from_bytes(f.data[2:4], "little", signed=True) * 0.001)
           for f in raw]
    # the node starts once the file exists, so frame 0 is the first, and none is missing
    assert idx == list(range(len(idx)))
    # every frame received more than 1 s before the kill is in the recovered file
    assert raw[-1].t_ns >= killed_ns - 1_000_000_000
    assert len(samples) == len(raw)
    assert [s.counter for s in samples] == [i % 256 for i in idx]
    meta = mcapio.read_summary_metadata(fixed)
    assert meta["recovered"] == "true" and int(meta["frames"]) == len(raw)
    test_meta = mcapio.read_test_metadata(fixed)
    assert test_meta["software_version"] and test_meta["layout"] == layout
    with mcapio.McapSource(fixed) as src:
        assert src.layout == layout


def _recording(make_frame: MakeFrame, path: Path, n: int = 3000,
               layout: str = "per-sample") -> Path:
    with Recorder(path, chunk_interval_s=0.1, layout=layout) as rec:
        t0 = time.monotonic()
        for i in range(n):
            rec.on_frame(make_frame("STRAIN", 1_700_000_000 + i / 2000, i))
            if i % 500 == 499:  # several chunks: wait out the chunk interval
                while time.monotonic() - t0 < 0.12 * (i // 500 + 1):
                    time.sleep(0.01)
    return path


def _chunk_span(path: Path, k: int) -> tuple[int, int]:
    """Offset and length of the k-th chunk record of a complete file."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    ci = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[k]
    return ci.chunk_start_offset, ci.chunk_length


def test_corrupt_and_foreign_files_give_clear_errors(make_frame: MakeFrame,
                                                     tmp_path: Path) -> None:
    good = _recording(make_frame, tmp_path / "good.mcap")
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("this is not a recording\n")
    with pytest.raises(RecordingError, match=r"notes\.mcap: not an MCAP file"):
        mcapinfo.read_info(not_mcap)
    with pytest.raises(RecordingError, match=r"notes\.mcap: not an MCAP"):
        recover(not_mcap, tmp_path / "o.mcap")
    with pytest.raises(RecordingError, match="no such recording"):
        list(mcapio.iter_raw(tmp_path / "missing.mcap"))
    data = bytearray(good.read_bytes())
    # garble the middle of a chunk, keeping the magic at both ends
    mid = _chunk_span(good, 1)[0] + 200
    data[mid:mid + 400] = random.Random(5).randbytes(400)
    garbled = tmp_path / "garbled.mcap"
    garbled.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"garbled\.mcap"):
        list(mcapio.iter_raw(garbled))
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match=r"empty\.mcap"):
        mcapinfo.read_info(empty)


@pytest.mark.parametrize("layout", ["per-sample", "batched"])
def test_recover_skips_a_corrupt_chunk_and_keeps_the_rest(make_frame: MakeFrame,
                                                           tmp_path: Path, layout: str) -> None:
    good = _recording(make_frame, tmp_path / "good.mcap", layout=layout)
    n_all = sum(1 for _ in mcapio.iter_raw(good))
    data = bytearray(good.read_bytes())
    info = mcapinfo.read_info(good)
    assert info.chunk_count >= 4
    # flip bytes inside the compressed payload of the second chunk (CRC then fails)
    start, length = _chunk_span(good, 1)
    pos = start + length - 20
    data[pos:pos + 8] = bytes(b ^ 0xFF for b in data[pos:pos + 8])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(data[: len(data) - 300]))  # and torn tail
    res = recover(cut, tmp_path / "out.mcap")
    assert res.bad_chunks == 1 and res.truncated
    got = sum(1 for _ in mcapio.iter_raw(tmp_path / "out.mcap"))
    assert 0 < got < n_all
    # a complete file is copied whole
    res2 = recover(good, tmp_path / "copy.mcap")
    assert not res2.truncated and res2.frames == n_all


def test_recover_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 5)
    assert recover_cmd.main([str(bogus), str(tmp_path / "o.mcap")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rigtwin recover: error:") and "bogus.mcap" in err
