"""Recording format 2 (protobuf MCAP): the wire bytes against the protobuf package's own
parser and mcap-protobuf-support's decoder, v1 -> v2 upgrade equality, recover of both
formats, and Rerun's MCAP loader decoding the signals."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from daq import mcapinfo, mcapio, mcapv2
from daq.errors import RecordingError
from daq.mcapcopy import ExtraChannel, copy_with_channels
from daq.mcapupgrade import upgrade
from daq.proto import schemas, wire
from daq.recorder import Recorder
from daq.recover import recover
from daq.schema import FORMAT_KEY, TEST_METADATA, Event, RawFrame
from rigtwin.cli import main as cli

MakeFrame = Callable[..., can.Message]
T0_NS = 1_700_000_000_000_000_000


def _frames() -> list[tuple[int, can.Message]]:
    """Every field set one way or the other, and timestamps with 0 and 1 ns parts."""
    return [
        (T0_NS + 123_456_789, can.Message(arbitration_id=0x110, data=bytes(range(8)),
                                          is_extended_id=False, channel="vcan0")),
        (T0_NS, can.Message(arbitration_id=0x1ABCDEF0, data=b"\xff", is_extended_id=True,
                            is_rx=False)),
        (T0_NS + 1, can.Message(arbitration_id=0x123, data=bytes(range(12)), is_fd=True,
                                bitrate_switch=True, error_state_indicator=True,
                                is_extended_id=False)),
        (T0_NS + 999_999_999, can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=4,
                                          is_extended_id=False)),
        (5_000_000_000, can.Message(arbitration_id=0, is_error_frame=True, data=b"\x00" * 8,
                                    is_extended_id=False)),
    ]


def test_raw_frames_parse_with_the_protobuf_package() -> None:
    cls = schemas.message_class(schemas.RAW_SCHEMA_NAME, mcapv2.raw_schema())
    enc = wire.RawEncoder()
    dec = mcapv2.RawDecoder(mcapv2.raw_schema())
    for t_ns, msg in _frames():
        payload = enc.encode(msg, t_ns, "can1")
        m = cls.FromString(payload)
        assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == t_ns
        assert 0 <= m.timestamp.nanos < 10**9
        assert (m.BusChannel, m.ID, m.IDE, bytes(m.DataBytes), m.DataLength) == \
            ("can1", msg.arbitration_id, msg.is_extended_id, bytes(msg.data), len(msg.data))
        dlc = can.util.len2dlc(len(msg.data)) if msg.is_fd else msg.dlc
        assert dlc == m.DLC
        assert (m.Dir == 1, m.EDL, m.BRS, m.ESI, m.RTR, m.ErrorFrame) == \
            (not msg.is_rx, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator,
             msg.is_remote_frame, msg.is_error_frame)
        # and our reader gives the record the JSON reader gave for the same frame
        assert dec.frame(payload) == RawFrame(
            t_ns, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, "can1", dlc,
            msg.is_rx, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator,
            msg.is_remote_frame, msg.is_error_frame)


def test_signal_layout_against_the_protobuf_parser() -> None:
    names = tuple(f"s{i}" for i in range(18))  # past field 15: two-byte tags too
    spec = schemas.SignalSpec("WIDE", names, ("",) * len(names))
    fds = mcapv2.signal_schema(spec)
    cls = schemas.message_class(spec.full_name, fds)
    values = {n: (-1.5) ** i if i % 3 else 0.0 for i, n in enumerate(names)}
    values["s4"] = math.inf
    payload = wire.SignalLayout(spec).encode(values, T0_NS + 7)
    m = cls.FromString(payload)
    assert {n: getattr(m, n) for n in names} == values
    assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == T0_NS + 7
    dec = mcapv2.SampleDecoder("WIDE", spec.full_name, fds)
    assert dec.layout.unpack(payload) == tuple(values.values())
    # another writer (upb: field-number order, zeros omitted) takes the schema path
    other = cls.FromString(payload).SerializeToString()
    assert other != payload and dec.layout.unpack(other) is None
    for p in (payload, other):
        s = dec.sample(T0_NS + 7, T0_NS + 9, p)
        assert s.values == values and s.counter is None and s.rx_t_ns == T0_NS + 9
    cols = dec.columns([payload, other, payload])
    assert cols.shape == (len(names), 3)
    assert np.array_equal(cols[:, 1], np.array(list(values.values())))


def test_events_are_foxglove_logs_and_lossless() -> None:
    cls = schemas.message_class(schemas.LOG_SCHEMA_NAME, mcapv2.log_schema())
    dec = mcapv2.EventDecoder(mcapv2.log_schema())
    evs = [Event(T0_NS, "gap", "STRAIN", "[gap] 2 frames lost — µ",
                 {"dropped": 2, "start_ns": T0_NS - 5, "nested": {"a": [1, 2.5, None]}}),
           Event(T0_NS + 1, "start", "", "", {}),
           Event(T0_NS + 2, "bus_error", "0x4", "error frame", {"id": 4})]
    for ev in evs:
        payload = mcapv2.event_bytes(ev)
        m = cls.FromString(payload)
        assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == ev.t_ns
        assert m.name == ev.source and m.message == f"[{ev.kind}] {ev.detail}"
        assert m.level == wire.log_level(ev.kind)
        assert dec.event(payload) == ev
    assert cls.FromString(mcapv2.event_bytes(evs[2])).level == schemas.LOG_LEVELS["ERROR"]


def _scenario(make_frame: MakeFrame, n: int = 600) -> list[can.Message]:
    """STRAIN and ACCEL with two frames dropped, an unknown id, an error frame, status."""
    out: list[can.Message] = []
    t0 = 1_700_000_000.0
    for i in range(n):
        t = t0 + i * 0.0005
        if i not in (50, 51):
            out.append(make_frame("STRAIN", t, i, axle_left_mV=0.001 * (i % 97) - 0.04))
        out.append(make_frame("ACCEL", t + 0.0001, i, bar_left_m_per_s2=-0.05 * (i % 13)))
        if i % 40 == 0:
            out.append(make_frame("RIG_STATUS", t + 0.0002, i // 40))
    out.append(can.Message(timestamp=t0 + 0.01, arbitration_id=0x555, data=b"\x01\x02",
                           is_extended_id=False, channel="vcan0"))
    out.append(can.Message(timestamp=t0 + 0.02, arbitration_id=0x4, is_error_frame=True,
                           data=b"\x00" * 8, is_extended_id=False, channel="vcan0"))
    return sorted(out, key=lambda m: m.timestamp)


def _record(path: Path, msgs: list[can.Message], version: int, **kw: object) -> Path:
    with Recorder(path, format_version=version, fsync=False, metadata={"test_id": 3},
                  **kw) as rec:  # type: ignore[arg-type]
        for m in msgs:
            rec.on_frame(m)
    return path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory,
             make_frame: MakeFrame) -> tuple[Path, Path]:
    """The same frames recorded as format 1 and format 2."""
    d = tmp_path_factory.mktemp("fmt")
    msgs = _scenario(make_frame)
    return _record(d / "v1.mcap", msgs, 1), _record(d / "v2.mcap", msgs, 2)


def test_recorder_output_decodes_with_mcap_protobuf(recorded: tuple[Path, Path]) -> None:
    _v1, v2 = recorded
    counts: dict[str, int] = {}
    with open(v2, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == "protobuf"
            assert channel.message_encoding == "protobuf"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic.startswith("/signals/"):
                ts = decoded.timestamp
                assert ts.seconds * 10**9 + ts.nanos == message.log_time
            if channel.topic == "/signals/STRAIN":
                fields = [f.name for f in decoded.DESCRIPTOR.fields]
                assert fields == ["timestamp", "output_shaft_mV", "axle_left_mV",
                                  "axle_right_mV", "counter", "overload_output_shaft",
                                  "overload_axle_left", "overload_axle_right"]
                units = json.loads(channel.metadata["units"])
                assert units["axle_left_mV"] == "mV" and units["counter"] == ""
    assert counts["/signals/STRAIN"] == 598 and counts["/signals/ACCEL"] == 600
    assert counts["/can/raw"] == 598 + 600 + 15 + 2
    with mcapio.McapSource(v2) as src:
        assert src.format_version == 2
        assert src.metadata()[TEST_METADATA][FORMAT_KEY] == "2"


def test_both_formats_read_back_the_same(recorded: tuple[Path, Path]) -> None:
    v1, v2 = recorded
    assert list(mcapio.iter_raw(v1)) == list(mcapio.iter_raw(v2))
    assert list(mcapio.iter_samples(v1)) == list(mcapio.iter_samples(v2))
    strip = [(e.kind, e.source, e.detail, e.data) for e in mcapio.iter_events(v1)]
    assert strip == [(e.kind, e.source, e.detail, e.data) for e in mcapio.iter_events(v2)]
    assert {"gap", "unknown_id", "bus_error"} <= {k for k, *_ in strip}
    i1, i2 = mcapinfo.read_info(v1), mcapinfo.read_info(v2)
    assert (i1.frames, i1.dropped, i1.event_counts, i1.start_ns, i1.end_ns) == \
        (i2.frames, i2.dropped, i2.event_counts, i2.start_ns, i2.end_ns)
    assert i2.file_size_bytes < i1.file_size_bytes
    with mcapio.McapSource(v2) as src:
        t, names, vals = src.signal_columns("STRAIN")
        ref = list(src.samples(["STRAIN"]))
    assert np.array_equal(t, [s.t_ns for s in ref])
    for k, name in enumerate(names):
        assert np.array_equal(vals[k], [s.values[name] for s in ref])
    with mcapio.McapSource(v1) as s1, mcapio.McapSource(v2) as s2:
        t1, t2 = s1.signal_table(), s2.signal_table()  # v1: through samples()
    assert set(t1) == set(t2) == {"STRAIN", "ACCEL", "RIG_STATUS"}
    for m, (tt, nn, vv) in t2.items():
        assert np.array_equal(tt, t1[m][0]) and set(nn) == set(t1[m][1])
        for k, name in enumerate(nn):
            assert np.array_equal(vv[k], t1[m][2][t1[m][1].index(name)])


def test_upgrade_keeps_frames_samples_events_and_refuses_overwrite(
        recorded: tuple[Path, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    v1, v2 = recorded
    out = tmp_path / "up.mcap"
    assert cli(["upgrade", str(v1), str(out), "-q"]) == 0
    assert "format 2" in capsys.readouterr().out
    assert list(mcapio.iter_raw(out)) == list(mcapio.iter_raw(v1))
    assert list(mcapio.iter_samples(out)) == list(mcapio.iter_samples(v1))
    assert [(e.t_ns, e.kind, e.source, e.detail, e.data) for e in mcapio.iter_events(out)] \
        == [(e.t_ns, e.kind, e.source, e.detail, e.data) for e in mcapio.iter_events(v1)]
    m_old, m_new = mcapio.read_metadata(v1), mcapio.read_metadata(out)
    assert m_new[TEST_METADATA] == {**m_old[TEST_METADATA], FORMAT_KEY: "2",
                                    "upgraded_from": str(v1)}
    assert mcapio.read_attachments(out) == mcapio.read_attachments(v1)
    before = out.read_bytes()
    assert cli(["upgrade", str(v1), str(out), "-q"]) == 1  # exists: refused, untouched
    assert "up.mcap" in capsys.readouterr().err and out.read_bytes() == before
    assert cli(["upgrade", str(v1), str(out), "-q", "--force"]) == 0
    # a replay's --write-sim copy: its JSON /twin/* channel is carried over unchanged
    sim = copy_with_channels(v1, tmp_path / "v1.sim.mcap", [ExtraChannel(
        "/twin/x", "twin.X", {"type": "object"}, [(T0_NS + k, {"k": k}) for k in range(5)])])
    assert upgrade(sim, tmp_path / "sim2.mcap").copied == 5
    assert list(mcapio.iter_messages(tmp_path / "sim2.mcap", ["/twin/x"])) == \
        list(mcapio.iter_messages(sim, ["/twin/x"]))
    with mcapio.McapSource(tmp_path / "sim2.mcap") as src:
        assert src.format_version == 2 and len(list(src.samples(["STRAIN"]))) == 598
    with pytest.raises(RecordingError, match=r"v2\.mcap: already format version 2"):
        upgrade(v2, tmp_path / "again.mcap")
    assert not (tmp_path / "again.mcap").exists()


@pytest.mark.parametrize("version", [1, 2])
def test_recover_rebuilds_both_formats_and_marks_the_lost_chunk(
        make_frame: MakeFrame, tmp_path: Path, version: int) -> None:
    good = tmp_path / "good.mcap"
    with Recorder(good, chunk_interval_s=0.05, format_version=version, fsync=False) as rec:
        for i in range(1200):
            rec.on_frame(make_frame("STRAIN", 1_700_000_000 + i / 2000, i))
            if i % 240 == 239:  # several chunks: wait out the chunk interval
                time.sleep(0.06)
    with open(good, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 4
    ci = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[1]
    data = bytearray(good.read_bytes())
    pos = ci.chunk_start_offset + ci.chunk_length - 20
    data[pos:pos + 8] = bytes(b ^ 0xFF for b in data[pos:pos + 8])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(data[: len(data) - 300]))
    res = recover(cut, tmp_path / "out.mcap")
    assert res.bad_chunks == 1 and res.truncated
    with mcapio.McapSource(tmp_path / "out.mcap") as src:
        assert src.format_version == version
        gaps = [e for e in src.events() if e.kind == "gap"]
        n = sum(1 for _ in src.frames())
    assert [(g.t_ns, g.data["end_ns"]) for g in gaps] == \
        [(ci.message_start_time, ci.message_end_time)]
    assert 0 < n < 1200


def test_rerun_mcap_loader_decodes_the_signals(
        recorded: tuple[Path, Path], tmp_path: Path, rerun_env: dict[str, str]) -> None:
    rerun = Path(sys.executable).parent / "rerun"  # the rerun-sdk CLI beside this python
    if not rerun.exists():
        pytest.skip("rerun-sdk CLI not installed")
    from rerun.chunk import RrdReader  # lazy: rerun is slow to import, only this test needs it

    _v1, v2 = recorded
    rrd = tmp_path / "v2.rrd"
    subprocess.run([str(rerun), "mcap", "convert", str(v2), "-o", str(rrd)], check=True,
                   env=rerun_env, capture_output=True, timeout=120)
    got: dict[str, list[float]] = {}
    times: list[int] = []
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path != "/signals/STRAIN":
            continue
        rb = chunk.to_record_batch()
        col = "rigtwin.signals.STRAIN:message"
        if col not in rb.schema.names:
            continue  # the channel/schema description
        assert "message_log_time" in rb.schema.names
        times += [t.value for t in rb.column("message_log_time")]
        for row in rb.column(col).to_pylist():
            (msg,) = row
            for k, v in msg.items():
                if k != "timestamp":
                    assert isinstance(v, float), f"{k} is {type(v).__name__}, not a number"
                    got.setdefault(k, []).append(v)
    ref = list(mcapio.iter_samples(v2, ["STRAIN"]))
    assert sorted(times) == sorted(s.t_ns for s in ref)
    order = np.argsort(times, kind="stable")
    for name in ("output_shaft_mV", "axle_left_mV", "axle_right_mV", "counter"):
        assert np.array_equal(np.array(got[name])[order], [s.values[name] for s in ref])
