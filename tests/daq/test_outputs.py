"""Output files: never replaced without --force, never an input, claimed exclusively, and every
writing command checks before it starts (real files, real subprocesses, real exit codes)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from daq import mcapinfo
from daq.errors import OutputError
from daq.outputs import check_output, claimed_output, open_exclusive, same_file
from daq.recorder import Recorder
from daq.trigger import TriggerConfig
from rigtwin.cli import main

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "recordings" / "mass-release-1.mcap"
UNWRITABLE = Path("/sys")  # no file can be created there, not even by root


def _rigtwin(*args: str, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rigtwin.cli", *args], capture_output=True,
                          text=True, timeout=120, cwd=kw.pop("cwd", REPO), **kw)  # type: ignore


def test_check_output_refuses_what_it_must(tmp_path: Path) -> None:
    old = tmp_path / "old.mcap"
    old.write_bytes(b"precious")
    with pytest.raises(OutputError, match=r"old\.mcap: recording already exists \(8 bytes\)"):
        check_output(old, what="recording")
    assert check_output(old, force=True) == old
    link = tmp_path / "link.mcap"
    os.link(old, link)
    assert same_file(old, link)
    with pytest.raises(OutputError, match=r"is the input .*old\.mcap.*even with --force"):
        check_output(link, force=True, inputs=[old])
    with pytest.raises(OutputError, match=r"directory .*missing does not exist"):
        check_output(tmp_path / "missing" / "x.mcap")
    with pytest.raises(OutputError, match="cannot create output in /sys"):
        check_output(UNWRITABLE / "x.mcap")
    with pytest.raises(OutputError, match="is a directory"):
        check_output(tmp_path, force=True)
    assert check_output("/dev/null") == Path("/dev/null")  # written into, never replaced
    assert old.read_bytes() == b"precious" and not list(tmp_path.glob(".*probe*"))


def test_exclusive_create_and_force_never_replace_a_file_being_written(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with open_exclusive(path) as first:
        first.write(b"first")
        first.flush()
        with pytest.raises(OutputError, match="already exists"):
            open_exclusive(path)
        with pytest.raises(OutputError, match="being written by another process"):
            open_exclusive(path, force=True)
    assert path.read_bytes() == b"first"
    with open(path, "rb") as reader, open_exclusive(path, force=True) as second:
        second.write(b"second")
        second.flush()
        assert reader.read() == b"first"  # replaced by unlinking: a reader keeps the old file
    assert path.read_bytes() == b"second"


def test_claimed_output_is_removed_when_the_writer_fails(tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    with pytest.raises(RuntimeError), claimed_output(path) as p:
        assert p.exists() and p.stat().st_size == 0
        raise RuntimeError("writer failed")
    assert not path.exists()


def test_record_refuses_an_existing_recording_and_keeps_it(tmp_path: Path) -> None:
    rec = tmp_path / "existing.mcap"
    shutil.copy(SAMPLE, rec)
    before = rec.read_bytes()
    res = _rigtwin("record", "-i", "virtual", "-c", f"out-{os.getpid()}", "-o", str(rec),
                   "--duration", "0.2")
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert res.stderr.strip() == (f"rigtwin record: error: {rec}: recording already exists "
                                  f"({len(before)} bytes); --force replaces it")
    assert rec.read_bytes() == before
    res = _rigtwin("record", "-i", "virtual", "-c", f"out-{os.getpid()}", "-o", str(rec),
                   "--duration", "0.2", "--force", "-q")
    assert res.returncode == 0, res.stderr
    assert mcapinfo.read_info(rec).frames == 0  # replaced, as asked


def test_two_recorders_on_one_name_the_second_fails_the_first_is_valid(tmp_path: Path) -> None:
    out = tmp_path / "same.mcap"
    args = ["record", "-i", "virtual", "-c", f"same-{os.getpid()}", "-o", str(out),
            "--duration", "1.5", "-q"]
    procs = [subprocess.Popen([sys.executable, "-m", "rigtwin.cli", *args], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [(p.wait(timeout=120), *p.communicate()) for p in procs]
    codes = sorted(rc for rc, _out, _err in results)
    assert codes == [0, 1], results
    err = next(e for rc, _o, e in results if rc == 1)
    assert "same.mcap: recording already exists" in err and "Traceback" not in err
    info = mcapinfo.read_info(out)  # the winner's file is complete
    assert info.frames == 0 and "rigtwin.summary" in info.metadata


def test_triggered_recording_checks_every_name_before_arming(tmp_path: Path) -> None:
    t0 = time.monotonic()
    res = _rigtwin("record", "-i", "virtual", "-c", f"trig-{os.getpid()}", "--trigger", "any",
                   "-o", str(UNWRITABLE / "t.mcap"))
    took = time.monotonic() - t0
    assert res.returncode == 1 and "cannot create recording in /sys" in res.stderr
    print(f"read-only directory refused in {took:.2f} s (process start included)")
    assert took < 60  # it did not arm and wait for a trigger
    missing = tmp_path / "nope" / "t.mcap"
    with pytest.raises(OutputError, match="nope does not exist"):
        Recorder(missing, trigger=TriggerConfig(source="any"))
    out = tmp_path / "t.mcap"
    (tmp_path / "t-003.mcap").write_bytes(b"an earlier test")
    with pytest.raises(OutputError, match=r"t-003\.mcap: recording already exists"):
        Recorder(out, trigger=TriggerConfig(source="any"))  # later triggers would write it
    with pytest.raises(OutputError, match=r"t-003\.mcap"):
        Recorder(out, trigger=TriggerConfig(source="any", max_triggers=3))
    # two triggers write t.mcap and t-002.mcap only: allowed; t.mcap is claimed while armed
    rec = Recorder(out, trigger=TriggerConfig(source="any", max_triggers=2))
    assert out.exists() and out.stat().st_size == 0
    with pytest.raises(OutputError, match="already exists"):
        Recorder(out, trigger=TriggerConfig(source="any", max_triggers=1))
    rec.close()
    assert not out.exists()  # never fired: the empty claim is gone
    assert (tmp_path / "t-003.mcap").read_bytes() == b"an earlier test"


def test_recover_and_export_never_write_over_their_input(tmp_path: Path) -> None:
    a = tmp_path / "a.mcap"
    a.write_bytes(SAMPLE.read_bytes()[:300_000])  # a truncated recording
    b = tmp_path / "b.mcap"
    os.link(a, b)
    before = a.read_bytes()
    assert main(["recover", str(a), str(b), "--force"]) == 1
    assert a.read_bytes() == before
    out = tmp_path / "r.mcap"
    out.write_bytes(b"keep")
    assert main(["recover", str(a), str(out)]) == 1 and out.read_bytes() == b"keep"
    assert main(["recover", str(a), str(out), "--force"]) == 0
    assert mcapinfo.read_info(out).frames > 0
    csv = tmp_path / "a.csv"
    csv.write_text("keep")
    assert main(["export", str(a), "-f", "csv", "--beside"]) == 1 and csv.read_text() == "keep"
    hard = tmp_path / "hard.csv"
    os.link(a, hard)
    assert main(["export", str(a), "-f", "csv", "-o", str(hard), "--force"]) == 1
    assert a.read_bytes() == before


@pytest.mark.parametrize("argv", [
    ["simulate", "mass-release-1", "--out", "{old}"],
    ["model", "export", "--json", "{old}"],
    ["replay", "{rec}", "--summary", "{old}"],
    ["replay", "{rec}", "--write-sim", "{rec}", "--force"],
])
def test_other_writers_refuse_before_working(argv: list[str], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    old = tmp_path / "old.npz"
    old.write_bytes(b"keep")
    rec = tmp_path / "rec.mcap"
    shutil.copy(SAMPLE, rec)
    argv = [a.format(old=old, rec=rec) for a in argv]
    t0 = time.monotonic()
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert ("already exists" in err or "is the input" in err) and "Traceback" not in err
    assert old.read_bytes() == b"keep" and rec.read_bytes() == SAMPLE.read_bytes()
    assert time.monotonic() - t0 < 30  # refused up front, not after the run
    assert not rec.with_name("rec.summary.json").exists()
