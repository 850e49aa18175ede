"""``rigtwin view --web`` serves the viewer and the .rrd on 127.0.0.1 only."""

from __future__ import annotations

import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from rigtwin.cli import main


def _small_rrd(path: Path) -> Path:
    rr = pytest.importorskip("rerun")
    rec = rr.RecordingStream("rigtwin-view-test")
    rec.save(str(path))
    rec.log("x", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    return path


@pytest.fixture(scope="module")
def dashboard_rrd(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """The bytes of a real dashboard .rrd as ``rigtwin replay --rrd`` writes it."""
    pytest.importorskip("rerun")
    from tests.twin.views._dashboard_data import synthetic_run
    from twin.views.dashboard import write_rrd

    path = write_rrd(tmp_path_factory.mktemp("dash") / "dash.rrd", synthetic_run())
    return path.read_bytes()


def test_missing_file_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", str(tmp_path / "nope.rrd"), "--web"]) == 1
    assert "nope.rrd" in capsys.readouterr().err


def test_web_viewer_serves_the_file_on_loopback(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    rrd = _small_rrd(tmp_path / "x.rrd")  # served verbatim; the viewer parses it
    env = {"XDG_CONFIG_HOME": str(tmp_path), "XDG_DATA_HOME": str(tmp_path),
           "PATH": str(Path(sys.executable).parent), "HOME": str(tmp_path)}
    proc = subprocess.Popen([sys.executable, "-m", "rigtwin.cli", "view", str(rrd), "--web",
                             "--web-viewer-port", "0", "--duration", "30"],
                            stdout=subprocess.PIPE, text=True, env=env)
    children: list[str] = []
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        url = line.split(": ", 1)[1].strip()
        parts = urllib.parse.urlsplit(url)
        assert parts.hostname == "127.0.0.1"
        data_url = urllib.parse.parse_qs(parts.query)["url"][0]
        assert urllib.parse.urlsplit(data_url).hostname == "127.0.0.1"
        with urllib.request.urlopen(data_url, timeout=10) as resp:
            assert resp.read() == rrd.read_bytes()
            assert resp.headers["Access-Control-Allow-Origin"] == "*"
        with urllib.request.urlopen(f"http://127.0.0.1:{parts.port}/", timeout=10) as resp:
            assert b"<html" in resp.read().lower()
        children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                                  text=True).stdout.split()
        assert children  # the rerun web viewer process
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    for pid in children:  # stopped with us, not orphaned
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(
            f"/proc/{pid}/status").read_text().lower()


@pytest.mark.parametrize("head, expect", [
    (b"\x89MCAP0\r\n" + bytes(64), "MCAP recording, not a dashboard"),
    (b"garbage, not a recording", "not a Rerun recording"),
])
def test_a_file_that_is_not_an_rrd_is_refused(tmp_path: Path, head: bytes, expect: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "x.rrd"
    path.write_bytes(head)
    assert main(["view", str(path), "--web", "--duration", "0"]) == 1
    err = capsys.readouterr().err
    assert str(path) in err and expect in err


def test_an_rrd_written_by_rerun_passes_the_check(tmp_path: Path,
                                                  dashboard_rrd: bytes) -> None:
    from rigtwin.commands.view import _not_an_rrd

    path = _small_rrd(tmp_path / "real.rrd")
    assert path.stat().st_size > 0
    assert _not_an_rrd(path) == ""
    dash = tmp_path / "dash.rrd"
    dash.write_bytes(dashboard_rrd)
    _not_an_rrd(dash)  # rerun imported
    t0 = time.perf_counter()
    assert _not_an_rrd(dash) == ""
    print(f"check of a {len(dashboard_rrd) / 1e6:.1f} MB dashboard .rrd: "
          f"{(time.perf_counter() - t0) * 1e3:.1f} ms")


@pytest.mark.parametrize("cut", ["empty", "header", "first message", "third", "half",
                                 "last chunk", "footer"])
def test_a_truncated_or_header_only_rrd_is_refused(
    tmp_path: Path, dashboard_rrd: bytes, cut: str, capsys: pytest.CaptureFixture[str]
) -> None:
    n = len(dashboard_rrd)
    size = {"empty": 0, "header": 12, "first message": 100, "third": n // 3, "half": n // 2,
            "last chunk": n - 200, "footer": n - 20}[cut]
    path = tmp_path / "cut.rrd"
    path.write_bytes(dashboard_rrd[:size])
    assert main(["view", str(path), "--web", "--duration", "0"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith(f"rigtwin view: error: {path}: ")
    assert ("empty file" if cut == "empty" else "truncated") in err
