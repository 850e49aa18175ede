"""Copying a recording with added channels keeps every original record and merges by time."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from daq.errors import RecordingError
from daq.mcapcopy import ExtraChannel, copy_with_channels
from daq.mcapinfo import read_info
from daq.mcapio import iter_messages, read_attachments, read_metadata

SRC = Path(__file__).resolve().parents[2] / "recordings" / "mass-release-1.mcap"


def _extra(start_ns: int, n: int = 50, topic: str = "/twin/simulated") -> ExtraChannel:
    rows = ((start_ns + 1_000_000 * i, {"timestamp_ns": start_ns + 1_000_000 * i, "x": 0.5 * i})
            for i in range(n))
    return ExtraChannel(topic, "test.x", {"type": "object"}, rows)


def test_copy_keeps_everything_and_adds_the_channel(tmp_path: Path) -> None:
    info = read_info(SRC)
    assert info.start_ns is not None
    dst = copy_with_channels(SRC, tmp_path / "c.mcap",
                             [_extra(info.start_ns), _extra(info.start_ns, 20, "/twin/b")],
                             metadata={"rigtwin.twin": {"model": "rig"}})
    got = read_info(dst)
    assert got.channels == {**info.channels, "/twin/simulated": 50, "/twin/b": 20}
    assert read_attachments(dst) == read_attachments(SRC)
    meta = read_metadata(dst)
    assert meta["rigtwin.twin"] == {"model": "rig"}
    assert {k: v for k, v in meta.items() if k != "rigtwin.twin"} == read_metadata(SRC)
    orig = sorted((t, log, data) for t, log, _p, data in iter_messages(SRC))
    copied = list(iter_messages(dst))
    assert sorted((t, log, data) for t, log, _p, data in copied
                  if not t.startswith("/twin/")) == orig
    logs = [log for _t, log, _p, _d in copied]
    assert logs == sorted(logs)  # merged by log time
    extra = [json.loads(d) for t, _l, _p, d in copied if t == "/twin/simulated"]
    assert [e["x"] for e in extra] == [0.5 * i for i in range(50)]


def test_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="already has channel"):
        copy_with_channels(SRC, tmp_path / "c.mcap", [_extra(0, topic="/can/raw")])
    assert not (tmp_path / "c.mcap").exists() and not (tmp_path / "c.mcap.part").exists()
    same = tmp_path / "same.mcap"
    shutil.copy(SRC, same)
    with pytest.raises(RecordingError, match="refusing to overwrite"):
        copy_with_channels(same, same, [])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(SRC.read_bytes()[:5000])
    with pytest.raises(RecordingError, match=r"cut\.mcap"):
        copy_with_channels(cut, tmp_path / "d.mcap", [])
    with pytest.raises(RecordingError, match="cannot write"):
        copy_with_channels(SRC, tmp_path / "no" / "dir" / "d.mcap", [])
