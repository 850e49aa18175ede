"""Export through python-can's writers, read back with python-can's readers."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can
import pytest

from daq import mcapio
from daq.errors import ConfigError, RecordingError
from daq.export import EXPORT_FORMATS, export
from daq.recorder import Recorder
from rigtwin.commands import export as export_cmd

MakeFrame = Callable[..., can.Message]


@pytest.fixture
def recording(make_frame: MakeFrame, tmp_path: Path) -> Path:
    path = tmp_path / "src.mcap"
    with Recorder(path, channel="vcan0") as rec:
        for i in range(300):
            t = 1_700_000_000.0 + i * 0.0005
            rec.on_frame(make_frame("STRAIN", t, i, axle_right_mV=i * 0.01))
            rec.on_frame(make_frame("ACCEL", t + 0.0001, i))
        rec.on_frame(can.Message(timestamp=1_700_000_001.0, arbitration_id=0x1234567,
                                 is_extended_id=True, data=b"\xde\xad", channel="vcan0"))
    return path


FRAME_FORMATS = sorted(n for n, f in EXPORT_FORMATS.items() if f.factory is not None)


@pytest.mark.parametrize("fmt", FRAME_FORMATS)
def test_export_round_trips_through_python_can(recording: Path, tmp_path: Path,
                                               fmt: str) -> None:
    out, n = export(recording, fmt, tmp_path / f"out{EXPORT_FORMATS[fmt].suffix}")
    raw = list(mcapio.iter_raw(recording))
    assert n == len(raw) == 601
    back = list(can.LogReader(out))
    if fmt == "trc":  # python-can's TRC writer skips remote and error frames: none here
        assert not any(f.is_remote_frame or f.is_error_frame for f in raw)
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in back] == [
        (f.arbitration_id, f.data, f.is_extended_id) for f in raw]
    # relative timing survives (ASC stores times relative to the start)
    t_back = [m.timestamp - back[0].timestamp for m in back]
    t_raw = [(f.t_ns - raw[0].t_ns) / 1e9 for f in raw]
    assert max(abs(a - b) for a, b in zip(t_back, t_raw, strict=True)) < 2e-6


def test_export_cli_and_errors(recording: Path, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):  # beside the input only when asked
        export_cmd.main([str(recording), "--format", "candump"])
    capsys.readouterr()
    assert export_cmd.main([str(recording), "--format", "candump", "--beside"]) == 0
    default_out = recording.with_suffix(".log")
    assert default_out.exists() and "exported 601 frames" in capsys.readouterr().out
    first = default_out.read_text().splitlines()[0]
    assert first.startswith("(1700000000.000000) vcan0 110#")
    with pytest.raises(ConfigError, match="xls"):
        export(recording, "xls")
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(recording.read_bytes()[:-100])
    assert export_cmd.main([str(broken), "-f", "csv", "-o", str(tmp_path / "b.csv")]) == 1
    assert capsys.readouterr().err.startswith("rigtwin export: error:")
    assert not (tmp_path / "b.csv").exists()  # nothing half-written on a bad input
    with pytest.raises(RecordingError):
        export(broken, "csv")


def test_mf4_is_offered_when_asammdf_is_installed() -> None:
    pytest.importorskip("asammdf")
    assert "mf4" in EXPORT_FORMATS  # and so the round trip above runs for it
