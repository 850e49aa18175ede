"""The format-2 file layout of issue 11's size work: sequence 0, message indexes kept (Foxglove
needs them); the column reader (through the index, or scanning the chunk records of a file
without message indexes) against mcap-protobuf-support's own decoder; ``sample_table``."""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Message, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import IndexType, Writer
from mcap_protobuf.decoder import DecoderFactory

from daq import mcapinfo, mcapio
from daq.codec import DecodedSample
from daq.mcapwrite import FastWriter
from daq.recorder import Recorder
from daq.source import sample_table

MakeFrame = Callable[..., can.Message]


@pytest.fixture(scope="module")
def v2(tmp_path_factory: pytest.TempPathFactory, make_frame: MakeFrame) -> Path:
    """1 s of STRAIN and ACCEL at 2 kHz and RIG_STATUS at 50 Hz, in chunks of 0.15 s."""
    path = tmp_path_factory.mktemp("layout") / "v2.mcap"
    t0 = 1_700_000_000.0
    with Recorder(path, fsync=False, chunk_interval_s=0.5) as rec:
        for i in range(2000):
            t = t0 + i * 0.0005
            rec.on_frame(make_frame("STRAIN", t, i, axle_left_mV=0.001 * (i % 97) - 0.04))
            rec.on_frame(make_frame("ACCEL", t + 0.0001, i, bar_left_m_per_s2=0.05 * (i % 13)))
            if i % 40 == 0:
                rec.on_frame(make_frame("RIG_STATUS", t + 0.0002, i // 40))
            if i % 300 == 299 and rec._sink is not None:
                rec._sink._next_flush = 0  # chunks close by wall time: end this one now
    return path


def _reference(path: Path, topic: str, lo: int, hi: int) -> tuple[list[int], dict[str, list]]:
    """Log times and fields of ``topic`` in [lo, hi) by mcap-protobuf-support's decoder."""
    t: list[int] = []
    vals: dict[str, list[float]] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _s, _c, msg, dec in reader.iter_decoded_messages(topics=[topic]):
            if lo <= msg.log_time < hi:
                t.append(msg.log_time)
                for f in dec.DESCRIPTOR.fields:
                    if f.name != "timestamp":
                        vals.setdefault(f.name, []).append(getattr(dec, f.name))
    return t, vals


def test_sequence_zero_and_every_chunk_message_indexed(v2: Path) -> None:
    with open(v2, "rb") as fh:
        records = list(StreamReader(fh).records)
    msgs = [r for r in records if isinstance(r, Message)]
    assert len(msgs) > 8000 and all(m.sequence == 0 for m in msgs)
    indexed = sum(len(r.records) for r in records if isinstance(r, MessageIndex))
    assert indexed == len(msgs)
    with mcapio.McapSource(v2) as src:
        assert len(src.summary.chunk_indexes) >= 5
        assert all(ci.message_index_offsets for ci in src.summary.chunk_indexes)
    info = mcapinfo.read_info(v2)
    assert info.frames == 2000 + 2000 + 50 and not info.damaged


def test_columns_by_chunk_scan_match_the_protobuf_decoder(v2: Path) -> None:
    with mcapio.McapSource(v2) as src:
        t_all, _n, _v = src.signal_columns("STRAIN")
        lo, hi = int(t_all[123]), int(t_all[1789])  # a window inside the file
        table = src.signal_table(["STRAIN", "ACCEL", "RIG_STATUS"], lo, hi)
    for message, (t, names, vals) in table.items():
        ref_t, ref = _reference(v2, f"/signals/{message}", lo, hi)
        assert t.tolist() == ref_t and len(ref_t) > 0
        assert set(names) == set(ref)
        for k, name in enumerate(names):
            assert np.array_equal(vals[k], np.asarray(ref[name], dtype=float)), name
    assert table["STRAIN"][0].size == 1789 - 123


def test_a_file_without_message_indexes_reads_the_same(v2: Path, tmp_path: Path) -> None:
    """Another writer's file without message indexes: the chunk records are scanned."""
    bare = tmp_path / "unindexed.mcap"
    with open(v2, "rb") as fin, open(bare, "wb") as fout:
        reader = make_reader(fin)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(fout, index_types=IndexType.CHUNK)
        w.start(profile="rigtwin", library="test")
        sids = {sid: w.register_schema(s.name, s.encoding, s.data)
                for sid, s in summary.schemas.items()}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id],
                                        dict(c.metadata))
                for cid, c in summary.channels.items()}
        for i, (_s, c, m) in enumerate(reader.iter_messages(log_time_order=False)):
            w.add_message(cids[c.id], m.log_time, m.data, m.publish_time, m.sequence)
            if i % 1500 == 1499:
                w._Writer__finalize_chunk()  # type: ignore[attr-defined]  # several chunks
        w.finish()
    with mcapio.McapSource(v2) as a, mcapio.McapSource(bare) as b:
        assert not any(ci.message_index_offsets for ci in b.summary.chunk_indexes)
        assert len(b.summary.chunk_indexes) > 3
        lo = int(a.signal_columns("ACCEL")[0][321])
        ta, tb = a.signal_table(start_ns=lo), b.signal_table(start_ns=lo)
    assert set(ta) == set(tb) == {"STRAIN", "ACCEL", "RIG_STATUS"}
    for name in ta:
        assert np.array_equal(ta[name][0], tb[name][0]) and ta[name][1] == tb[name][1]
        assert np.array_equal(ta[name][2], tb[name][2])


def test_sample_table_nan_for_missing_and_sorted_by_time() -> None:
    s = [DecodedSample("A", 30, 31, None, {"x": 1.0}),
         DecodedSample("A", 10, 11, None, {"x": 2.0, "y": 5}),
         DecodedSample("B", 20, 21, None, {"z": None}),  # type: ignore[dict-item]
         DecodedSample("A", 20, 21, None, {"y": "text"})]  # type: ignore[dict-item]
    table = sample_table(s)
    t, names, vals = table["A"]
    assert t.tolist() == [10, 20, 30] and names == ("x", "y")
    assert vals[0, 0] == 2.0 and math.isnan(vals[0, 1]) and vals[0, 2] == 1.0
    assert vals[1, 0] == 5.0 and math.isnan(vals[1, 1]) and math.isnan(vals[1, 2])
    assert table["B"][1] == ("z",) and math.isnan(table["B"][2][0, 0])


def test_fast_writer_is_byte_identical_to_mcaps_writer(v2: Path) -> None:
    """The recorder's FastWriter against the stock mcap Writer on the same messages (several
    channels, times out of order, chunks closed by size, sequence numbers other than 0)."""
    with open(v2, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        msgs = [(c.id, m.log_time, m.data, m.publish_time)
                for _s, c, m in reader.iter_messages(log_time_order=False)]
    msgs[10], msgs[11] = msgs[11], msgs[10]  # a late message: min/max bookkeeping
    outs = []
    for cls in (Writer, FastWriter):
        buf = io.BytesIO()
        w = cls(buf, chunk_size=64 * 1024)
        w.start(profile="rigtwin", library="test")
        for cid, c in sorted(summary.channels.items()):
            s = summary.schemas[c.schema_id]
            sid = w.register_schema(s.name, s.encoding, s.data)
            assert w.register_channel(c.topic, c.message_encoding, sid, dict(c.metadata)) == cid
        for i, (cid, log_t, data, pub_t) in enumerate(msgs):
            w.add_message(cid, log_t, data, pub_t, i % 7)
        w.finish()
        outs.append(buf.getvalue())
    stats = make_reader(io.BytesIO(outs[0])).get_summary().statistics  # type: ignore[union-attr]
    assert stats is not None and stats.chunk_count > 3 and stats.message_count == len(msgs)
    assert outs[1] == outs[0]
