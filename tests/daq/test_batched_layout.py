"""Format 2's batched layout: the same frames, samples and events as the per-sample layout,
read by every reader; decoded by mcap-protobuf-support and by Rerun (with a lens)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from daq import mcapinfo, mcapio
from daq.codec import CodecEvent, DecodedSample
from daq.errors import RecordingError
from daq.mcaplayout import relayout
from daq.recorder import Recorder
from daq.trigger import TriggerConfig
from rigtwin.cli import main as cli

MakeFrame = Callable[..., can.Message]
T0 = 1_700_000_000.0


def _scenario(make_frame: MakeFrame, n: int = 700) -> list[can.Message]:
    """STRAIN and ACCEL at 2 kHz with drops, a magnet release on RIG_STATUS, and frames of
    every odd kind: unknown ids, an error frame, a remote frame, CAN FD, Tx, a 2nd channel,
    an extended id and a known id with a bad length."""
    out: list[can.Message] = []
    for i in range(n):
        t = T0 + i * 0.0005
        if i not in (50, 51, 300):
            out.append(make_frame("STRAIN", t, i, axle_left_mV=0.001 * (i % 97) - 0.04))
        out.append(make_frame("ACCEL", t + 0.0001, i, bar_left_m_per_s2=-0.05 * (i % 13)))
        if i % 40 == 0:
            held = int(i < 400)
            out.append(make_frame("RIG_STATUS", t + 0.0002, i // 40, magnet_left=held,
                                  magnet_right=held))
    odd = [
        can.Message(arbitration_id=0x555, data=b"\x01\x02", is_extended_id=False),
        can.Message(arbitration_id=0x4, is_error_frame=True, data=b"\x00" * 8,
                    is_extended_id=False),
        can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(arbitration_id=0x123, data=bytes(range(12)), is_fd=True,
                    bitrate_switch=True, error_state_indicator=True, is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\xff", is_extended_id=True,
                    is_rx=False),
        can.Message(arbitration_id=0x110, data=b"\x01\x02\x03", is_extended_id=False),
    ]
    for k, m in enumerate(odd):
        m.timestamp = T0 + 0.01 + 0.031 * k
        m.channel = "vcan0"
        out.append(m)
    other = make_frame("STRAIN", T0 + 0.2, 7, channel="vcan1")
    out.append(other)
    return sorted(out, key=lambda m: m.timestamp)


def _record(path: Path, msgs: list[can.Message], layout: str, **kw: Any) -> Path:
    with Recorder(path, fsync=False, metadata={"test_id": 4}, layout=layout,
                  start_ns=int(T0 * 1e9), **kw) as rec:
        for m in msgs:
            rec.on_frame(m)
    return path


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory, make_frame: MakeFrame) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("layout")
    msgs = _scenario(make_frame)
    return _record(d / "ps.mcap", msgs, "per-sample"), _record(d / "b.mcap", msgs, "batched")


def _read(path: Path) -> dict[str, Any]:
    lo, hi = int((T0 + 0.05) * 1e9), int((T0 + 0.2) * 1e9)
    with mcapio.McapSource(path) as src:
        return {
            "layout": src.layout,
            "frames": list(src.frames()),
            "bus": [(t, m.arbitration_id, bytes(m.data), m.is_extended_id, m.dlc, m.is_rx,
                     m.is_fd, m.bitrate_switch, m.error_state_indicator, m.is_remote_frame,
                     m.is_error_frame) for t, m in src.bus_frames()],
            "window": list(src.frames(lo, hi)),
            "samples": list(src.samples()),
            "arrival": list(src.samples(file_order=True)),
            "strain_window": list(src.samples(["STRAIN"], lo, hi)),
            "table": src.signal_table(),
            "table_window": src.signal_table(None, lo, hi),
            "events": [(e.t_ns, e.kind, e.source, e.detail, e.data) for e in src.events()],
            "range": src.time_range_ns(),
        }


def test_both_layouts_read_back_the_same(pair: tuple[Path, Path]) -> None:
    ps, b = _read(pair[0]), _read(pair[1])
    assert (ps.pop("layout"), b.pop("layout")) == ("per-sample", "batched")
    for key in ("table", "table_window"):
        ta, tb = ps.pop(key), b.pop(key)
        assert ta.keys() == tb.keys() == {"STRAIN", "ACCEL", "RIG_STATUS"}
        for m, (t, names, v) in ta.items():
            assert np.array_equal(t, tb[m][0]) and names == tb[m][1]
            assert v.tobytes() == tb[m][2].tobytes()  # exactly, bit for bit
    assert ps == b
    # and what went in came out: every odd frame, the release, the drops
    assert len(b["frames"]) == len(b["bus"]) == 2 * 700 - 3 + 700 // 40 + 1 + 6 + 1
    assert {f.channel for f in b["frames"]} == {"vcan0", "vcan1"}
    assert any(f.is_fd and len(f.data) == 12 for f in b["frames"])
    assert [k for _t, k, *_ in b["events"]].count("release") == 2
    assert sum(e[4].get("dropped", 0) for e in b["events"] if e[1] == "gap") >= 3
    assert len(b["strain_window"]) > 250 and all(
        int((T0 + 0.05) * 1e9) <= s.t_ns < int((T0 + 0.2) * 1e9) for s in b["strain_window"])
    info_ps, info_b = mcapinfo.read_info(pair[0]), mcapinfo.read_info(pair[1])
    assert info_b.layout == "batched" and info_b.frames == info_ps.frames
    assert info_b.file_size_bytes < info_ps.file_size_bytes / 2
    assert (info_b.start_ns, info_b.end_ns) == (info_ps.start_ns, info_ps.end_ns)
    assert mcapio.read_test_metadata(pair[1])["layout"] == "batched"


def test_export_writes_the_same_files_from_both_layouts(pair: tuple[Path, Path],
                                                        tmp_path: Path) -> None:
    for fmt in ("candump", "csv"):
        outs = [tmp_path / f"{p.stem}.{fmt}" for p in pair]
        for p, out in zip(pair, outs, strict=True):
            assert cli(["export", "-f", fmt, str(p), "-o", str(out)]) == 0
        assert outs[0].read_bytes() == outs[1].read_bytes() and outs[0].stat().st_size > 1000


def test_batched_file_decodes_with_mcap_protobuf(pair: tuple[Path, Path]) -> None:
    """Foxglove's path: the schema records alone decode every batch into arrays."""
    ids: list[int] = []
    t: list[int] = []
    axle: list[float] = []
    with open(pair[1], "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, m in reader.iter_decoded_messages():
            if channel.topic == "/can/raw":
                t0 = m.timestamp.seconds * 10**9 + m.timestamp.nanos
                assert t0 == message.log_time == min(t0 + o for o in m.t_offset_ns)
                ids += list(m.ID)
                assert len(m.DataLength) == len(m.ID) == len(m.t_offset_ns)
            elif channel.topic == "/signals/STRAIN":
                origin = m.origin.seconds * 10**9 + m.origin.nanos
                t += [origin + round(s * 1e9) for s in m.t_s]
                axle += list(m.axle_left_mV)
                assert len(m.t_s) == len(m.counter) == len(m.rx_delay_ns)
                assert message.log_time == min(t[-len(m.t_s):])
    frames = list(mcapio.iter_raw(pair[0]))
    assert ids == [f.arbitration_id for f in frames]
    ref = sorted(mcapio.iter_samples(pair[0], ["STRAIN"]), key=lambda s: s.t_ns)
    order = np.argsort(t, kind="stable")
    assert np.array(t)[order].tolist() == [s.t_ns for s in ref]
    assert np.array(axle)[order].tolist() == [s.values["axle_left_mV"] for s in ref]


def test_rerun_reads_batches_and_a_lens_plots_them_per_sample(
        pair: tuple[Path, Path], tmp_path: Path, rerun_env: dict[str, str]) -> None:
    rerun = Path(sys.executable).parent / "rerun"
    if not rerun.exists():
        pytest.skip("rerun-sdk CLI not installed")
    import pyarrow as pa  # lazy: only this test needs pyarrow and rerun
    import pyarrow.compute as pc  # lazy: as above
    import rerun as rr  # lazy: as above
    from rerun.chunk import DeriveLens, RrdReader, Selector  # lazy: as above

    rrd = tmp_path / "b.rrd"
    subprocess.run([str(rerun), "mcap", "convert", str(pair[1]), "-o", str(rrd)], check=True,
                   env=rerun_env, capture_output=True, timeout=120)
    col = "rigtwin.signalbatch.STRAIN:message"
    rows = 0
    for chunk in RrdReader(rrd).stream():
        rb = chunk.to_record_batch()
        if chunk.entity_path == "/signals/STRAIN" and col in rb.schema.names:
            # as converted: one row per batch, each signal a list of doubles (no Scalars)
            assert not any(n.startswith("Scalars") for n in rb.schema.names)
            kind = rb.schema.field(col).type.value_type
            assert pa.types.is_list(kind.field("axle_left_mV").type)
            rows += rb.num_rows
    n_batches = sum(1 for _ in mcapio.McapSource(pair[1]).messages(["/signals/STRAIN"]))
    assert rows == n_batches
    # a lens (rerun-sdk 0.41, experimental) explodes each batch into one Scalars row per
    # sample on a "sample_time" timeline (ns since the file's origin)
    lens = (DeriveLens(col, output_entity="/plots/STRAIN/axle_left_mV", scatter=True)
            .to_timeline("sample_time", "duration_ns", Selector(".t_s[]").pipe(
                lambda a: pc.cast(pc.round(pc.multiply(a, 1e9)), pa.int64())))
            .to_component(rr.Scalars.descriptor_scalars(), Selector(".axle_left_mV[]")))
    times: list[int] = []
    values: list[float] = []
    for chunk in RrdReader(rrd).stream().lenses(lens):
        rb = chunk.to_record_batch()
        times += rb.column("sample_time").cast(pa.int64()).to_pylist()
        values += [v[0] for v in rb.column("Scalars:scalars").to_pylist()]
    t, names, v = mcapio.McapSource(pair[1]).signal_columns("STRAIN")
    origin = (int(t.min()) // 10**9) * 10**9
    order = np.argsort(times, kind="stable")
    assert (np.array(times)[order] + origin).tolist() == t.tolist()
    assert np.array(values)[order].tolist() == v[names.index("axle_left_mV")].tolist()


def test_a_cut_batch_is_an_error_naming_the_file(pair: tuple[Path, Path],
                                                 tmp_path: Path) -> None:
    """Batches cut short (another writer's bug) fail every reader with the file's name,
    never a traceback, and never read as zeros."""
    from mcap.writer import Writer  # lazy: only this test writes MCAP by hand

    with open(pair[1], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        msgs = [(c.topic, m.log_time, m.publish_time, m.data)
                for _s, c, m in reader.iter_messages(topics=["/can/raw", "/signals/STRAIN"])]
    for cut in (0.3, 0.7, 0.97):
        bad = tmp_path / f"cut{cut}.mcap"
        with open(bad, "wb") as fh:
            w = Writer(fh)
            w.start(profile="rigtwin", library="test")
            ids = {}
            for c in summary.channels.values():
                if c.topic in ("/can/raw", "/signals/STRAIN"):
                    s = summary.schemas[c.schema_id]
                    sid = w.register_schema(s.name, s.encoding, s.data)
                    ids[c.topic] = w.register_channel(c.topic, "protobuf", sid, c.metadata)
            for topic, log, pub, data in msgs[:40]:
                w.add_message(ids[topic], log, data[:int(len(data) * cut)], pub)
            w.finish()
        with mcapio.McapSource(bad) as src:
            reads: list[Callable[[], object]] = [
                lambda s=src: list(s.frames()), lambda s=src: list(s.samples()),
                lambda s=src: s.signal_table(), lambda s=src: s.time_range_ns()]
            for read in reads:
                with pytest.raises(RecordingError, match=rf"cut{cut}\.mcap"):
                    read()


def test_relayout_both_ways_keeps_everything(pair: tuple[Path, Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    ps, b = pair
    there = relayout(ps, tmp_path / "b2.mcap", "batched")
    back = tmp_path / "ps2.mcap"
    # the CLI: a format 2 input goes to its other layout by default
    assert cli(["upgrade", str(there.path), str(back), "-q"]) == 0
    assert "per-sample layout" in capsys.readouterr().out
    want = _read(ps)
    for path, layout in ((there.path, "batched"), (back, "per-sample")):
        got = _read(path)
        assert got.pop("layout") == layout
        for key in ("table", "table_window"):
            ta, tb = want[key], got.pop(key)
            for m, (t, _n, v) in ta.items():
                assert np.array_equal(t, tb[m][0]) and v.tobytes() == tb[m][2].tobytes()
        assert got == {k: x for k, x in want.items() if k not in ("layout", "table",
                                                                   "table_window")}
    assert there.frames == len(want["frames"]) and there.samples == len(want["samples"])
    with pytest.raises(RecordingError, match="already in the batched layout"):
        relayout(b, tmp_path / "x.mcap", "batched")
    assert cli(["upgrade", str(b), str(back), "-q"]) == 1  # exists, no --force
    assert "already exists" in capsys.readouterr().err


def test_receive_path_consumers_get_the_same_in_both_layouts(
        make_frame: MakeFrame, tmp_path: Path) -> None:
    """Listeners and the trigger see full samples at receive time whichever the layout."""
    msgs = _scenario(make_frame, 500)
    seen: dict[str, list[DecodedSample | CodecEvent]] = {}
    cfg = TriggerConfig(source="release", pre_s=0.05, post_s=0.05, mode="single",
                        max_triggers=1)
    for layout in ("per-sample", "batched"):
        got: list[DecodedSample | CodecEvent] = []
        with Recorder(tmp_path / f"{layout}.mcap", fsync=False, layout=layout,
                      listeners=[got.append], trigger=cfg) as rec:
            for m in msgs:
                rec.on_frame(m)
        seen[layout] = [x for x in got if not isinstance(x, CodecEvent) or
                        x.kind not in ("start", "stop")]
    assert seen["per-sample"] == seen["batched"]
    samples = [x for x in seen["batched"] if isinstance(x, DecodedSample)]
    assert all(len(s.values) == 7 for s in samples if s.message == "STRAIN")
    ps, b = (_read(tmp_path / f"{lay}.mcap") for lay in ("per-sample", "batched"))
    assert ps["frames"] == b["frames"] and ps["samples"] == b["samples"]
    assert 0 < len(b["frames"]) < len(msgs)  # the trigger window only
    assert [e[1] for e in b["events"]].count("trigger") == 1
