"""Streaming readers: same frames and signals as a full load, memory that follows the window
not the file, damaged chunks found, recovered holes kept visible, foreign files refused."""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory

from daq import mcapinfo, mcapio, mcapopen
from daq.errors import RecordingError
from daq.readers import open_source
from daq.recover import recover
from daq.schema import RAW_SCHEMA, RAW_SCHEMA_NAME, RAW_TOPIC, RawFrame, signal_schema
from daq.source import LOST_CHUNK
from rigtwin import cli
from twin.analysis.measured import load_measured
from twin.errors import MeasurementError

REPO = Path(__file__).resolve().parents[2]
SAMPLES = sorted((REPO / "recordings").glob("*.mcap"))


def _full_load(path: Path) -> tuple[list[RawFrame], dict[str, list[tuple[int, dict[str, float]]]]]:
    """The reference: mcap's own reader (protobuf decoded by mcap-protobuf-support, format 1
    by json), every message in file order, all in memory."""
    frames = []
    samples: dict[str, list[tuple[int, dict[str, float]]]] = {}
    decoders: dict[int, Any] = {}
    with open(path, "rb") as fh:
        for schema, ch, msg in make_reader(fh).iter_messages(log_time_order=False):
            if ch.message_encoding == "protobuf":
                if ch.id not in decoders:
                    decoders[ch.id] = DecoderFactory().decoder_for("protobuf", schema)
                m = decoders[ch.id](msg.data)
                d = {f.name: getattr(m, f.name) for f in m.DESCRIPTOR.fields}
                ts = d.pop("timestamp")
                d["timestamp_ns"] = ts.seconds * 10**9 + ts.nanos
            if ch.topic == RAW_TOPIC:
                frames.append(RawFrame.from_json(msg.data) if ch.message_encoding == "json" else
                              RawFrame(d["timestamp_ns"], d["ID"], bytes(d["DataBytes"]),
                                       d["IDE"], d["BusChannel"], d["DLC"], d["Dir"] == 0,
                                       d["EDL"], d["BRS"], d["ESI"], d["RTR"], d["ErrorFrame"]))
            elif ch.topic.startswith("/signals/"):
                if ch.message_encoding == "json":
                    d = json.loads(msg.data)
                samples.setdefault(ch.topic[9:], []).append((d.pop("timestamp_ns"), d))
    return frames, samples


@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: p.stem)
def test_streaming_gives_the_frames_and_signals_of_a_full_load(path: Path) -> None:
    frames, samples = _full_load(path)
    with open_source(path) as src:
        assert list(src.frames()) == frames
        fast = [(t, m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_error_frame)
                for t, m in src.bus_frames()]
        assert fast == [(f.t_ns, f.arbitration_id, f.data, f.is_extended_id, f.is_error_frame)
                        for f in frames]
        streamed = list(src.samples())
    t = [s.t_ns for s in streamed]
    assert t == sorted(t)  # sample-time order across chunks
    m = load_measured(path)
    for msg, rows in samples.items():
        ref_t = np.array([r[0] for r in rows], dtype=np.int64)
        order = np.argsort(ref_t, kind="stable")
        np.testing.assert_array_equal(m.blocks[msg].t_ns, ref_t[order])
        for name, v in m.blocks[msg].values.items():
            ref = np.array([float(r[1][name]) for r in rows])[order]
            np.testing.assert_array_equal(v, ref)
    assert m.gaps == ()


def _synthetic(path: Path, seconds: float, rate_hz: float = 200.0,
               release_s: float = 2.0) -> Path:
    """A rig-shaped file written directly (fast): raw + STRAIN samples, ~1 s chunks."""
    sig = {"axle_left_mV": "mV", "axle_right_mV": "mV", "output_shaft_mV": "mV"}
    t0 = 1_700_000_000_000_000_000
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=64 * 1024, compression=CompressionType.ZSTD)
        w.start("rigtwin", "test")
        raw = w.register_channel(RAW_TOPIC, "json", w.register_schema(
            RAW_SCHEMA_NAME, "jsonschema", json.dumps(RAW_SCHEMA).encode()))
        sch = signal_schema("STRAIN", sig)
        st = w.register_channel("/signals/STRAIN", "json", w.register_schema(
            sch["title"], "jsonschema", json.dumps(sch).encode()))
        ev = w.register_channel("/events", "json", w.register_schema(
            "rigtwin.Event", "jsonschema", b"{}"))
        w.add_metadata("rigtwin.test", {"experiment": "mass-release-1"})
        rel = t0 + round(release_s * 1e9)
        w.add_message(ev, rel, json.dumps({"timestamp_ns": rel, "kind": "release"}).encode(),
                      rel)
        for k in range(round(seconds * rate_hz)):
            t = t0 + round(k * 1e9 / rate_hz)
            f = RawFrame(t, 0x110, bytes(8), channel="vcan0")
            w.add_message(raw, t, f.to_json(), t)
            v = 1.0 + 0.1 * np.sin(k / 50) + (0.5 if t >= rel else 0.0)
            w.add_message(st, t, json.dumps({"timestamp_ns": t, "rx_timestamp_ns": t,
                                             "counter": k % 256, "axle_left_mV": v,
                                             "axle_right_mV": v,
                                             "output_shaft_mV": v}).encode(), t)
        w.finish()
    return path


def _peak(fn: object) -> int:
    tracemalloc.start()
    try:
        fn()  # type: ignore[operator]
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_does_not_grow_with_the_recording(tmp_path: Path) -> None:
    short = _synthetic(tmp_path / "short.mcap", 10.0)
    long = _synthetic(tmp_path / "long.mcap", 40.0)

    def play_like(p: Path) -> None:
        with open_source(p) as src:
            for _ in src.bus_frames():
                pass

    # 30 s more of recording: a full load grows by those frames, streaming by their chunk
    # index entries only (~2 kB per chunk in the summary)
    p_short, p_long = _peak(lambda: play_like(short)), _peak(lambda: play_like(long))
    f_short = _peak(lambda: list(mcapio.iter_raw(short)))
    f_long = _peak(lambda: list(mcapio.iter_raw(long)))
    assert f_long - f_short > 1e6  # the check can see growth
    assert p_long - p_short < 0.05 * (f_long - f_short), (p_short, p_long, f_short, f_long)
    # replay reads only the window around the release (here 2 s + 10 s of each file)
    m_short = _peak(lambda: load_measured(short, pre_s=1.0, post_s=5.0))
    m_long = _peak(lambda: load_measured(long, pre_s=1.0, post_s=5.0))
    assert m_long - m_short < 0.05 * (f_long - f_short), (m_short, m_long)
    assert load_measured(long, pre_s=1.0, post_s=5.0).block("STRAIN").t_ns.size == 1200


def _flip_chunk(src: Path, dst: Path, k: int) -> tuple[int, int]:
    data = bytearray(src.read_bytes())
    with open(src, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    ci = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[k]
    data[ci.chunk_start_offset + ci.chunk_length - 300] ^= 0x10  # one bit, inside the payload
    dst.write_bytes(bytes(data))
    return ci.message_start_time, ci.message_end_time


def test_a_bit_flip_is_found_recover_marks_the_hole_and_replay_refuses_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = REPO / "recordings" / "mass-release-2.mcap"
    flipped = tmp_path / "flip.mcap"
    lo, hi = _flip_chunk(rec, flipped, 2)
    info = mcapinfo.read_info(flipped)
    assert [(d.start_ns, d.end_ns) for d in info.damaged] == [(lo, hi)]
    assert cli.main(["info", str(flipped)]) == 0  # that chunk holds no event: not read
    assert "--verify checks every one" in capsys.readouterr().out
    assert cli.main(["info", "--verify", str(flipped)]) == 1
    out, err = capsys.readouterr()
    assert "1 DAMAGED" in out and "flip.mcap" in err and "recover" in err
    with pytest.raises(RecordingError, match=r"flip\.mcap: corrupt chunk.*\d\.\d{3} s\)"):
        list(mcapio.iter_raw(flipped))
    assert mcapinfo.read_info(rec).damaged == ()

    fixed = tmp_path / "fixed.mcap"
    res = recover(flipped, fixed)
    assert res.bad_chunks == 1
    info = mcapinfo.read_info(fixed)
    assert [(g.kind, g.start_ns, g.end_ns) for g in info.gaps] == [(LOST_CHUNK, lo, hi)]
    assert cli.main(["info", str(fixed)]) == 0
    assert f"gaps:      1 ({(hi - lo) / 1e9:.3f} s without data)" in capsys.readouterr().out
    m = load_measured(fixed)
    assert len(m.gaps) == 1
    assert cli.main(["replay", str(fixed), "-q", "--summary", str(tmp_path / "s.json")]) == 1
    err = capsys.readouterr().err
    assert "1 gap(s) in the analysis window" in err and "--allow-gaps" in err
    assert not (tmp_path / "s.json").exists()
    assert cli.main(["replay", str(fixed), "-q", "--allow-gaps",
                     "--summary", str(tmp_path / "s.json")]) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert [(g["start_ns"], g["end_ns"], g["kind"]) for g in summary["gaps"]] == \
        [(lo, hi, LOST_CHUNK)]


def _foreign(path: Path) -> Path:
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "someone else")
        cid = w.register_channel(RAW_TOPIC, "json",
                                 w.register_schema("foreign.Frame", "jsonschema", b"{}"))
        for k in range(10):
            w.add_message(cid, k, json.dumps({"id": k, "bytes": "00"}).encode(), k)
        w.finish()
    return path


@pytest.mark.parametrize("command", [
    ["info", "{f}"], ["export", "{f}", "-f", "csv", "-o", "{d}/o.csv"],
    ["recover", "{f}", "{d}/r.mcap"], ["play", "-i", "virtual", "-c", "readers-x", "{f}"],
    ["replay", "{f}", "-q", "--summary", "{d}/s.json"],
], ids=lambda c: c[0])
@pytest.mark.parametrize("kind", ["foreign", "magic-only", "two-magics"])
def test_foreign_and_empty_files_give_one_line_errors(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], command: list[str],
        kind: str) -> None:
    f = tmp_path / f"{kind}.mcap"
    if kind == "foreign":
        _foreign(f)
    else:
        f.write_bytes(mcapopen.MCAP_MAGIC * (1 if kind == "magic-only" else 2))
    argv = [a.format(f=f, d=tmp_path) for a in command]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f.name in err, err
    assert "Errno" not in err and "KeyError" not in err and "Traceback" not in err
    if kind == "foreign":  # replay reads no raw frames: it finds no test in the file
        assert "foreign.Frame" in err or "no release found" in err
    assert not (tmp_path / "r.mcap").exists()


def test_measured_window_error_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(MeasurementError, match=r"foreign\.mcap"):
        load_measured(_foreign(tmp_path / "foreign.mcap"))


def test_info_without_verify_reports_a_damaged_chunk_it_reads(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The first chunk is always read (the recording's start time): damage there is found
    without --verify, and the JSON says the file was not checked whole."""
    flipped = tmp_path / "flip0.mcap"
    lo, hi = _flip_chunk(REPO / "recordings" / "mass-release-2.mcap", flipped, 0)
    info = mcapinfo.read_info(flipped, verify=False)
    assert not info.verified and [(d.start_ns, d.end_ns) for d in info.damaged] == [(lo, hi)]
    assert cli.main(["info", str(flipped)]) == 1
    assert "1 DAMAGED" in capsys.readouterr().out
