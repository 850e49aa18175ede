"""daq.batchcodec against cantools, and the batched layout's wire encoding against the
protobuf package's parser."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daq.batchcodec import counter_reader, message_decoder
from daq.proto import batch, schemas
from daq.proto.wire import varint
from daq.schema import DEFAULT_DBC

FOREIGN_DBC = Path(__file__).with_name("data") / "foreign.dbc"
DBCS = [*sorted((Path(__file__).parents[2] / "dbc").glob("*.dbc")), FOREIGN_DBC]
MESSAGES = [(p.name, m) for p in DBCS
            for m in cantools.database.load_file(str(p), strict=True).messages]
#: what the numpy decoder leaves to cantools: a multiplexed message, a float signal, and a
#: signed 64-bit signal with an integer scale (exact in Python ints, not in int64)
FALLBACK = {"MUXED", "FLOATY", "WIDE_BE"}
RAW_CLS = schemas.message_class("rigtwin.CanDataFrameBatch",
                                schemas.descriptor_set(batch.raw_batch_file()))


def test_the_fallbacks_are_the_messages_numpy_cannot_decode_exactly() -> None:
    assert {m.name for _f, m in MESSAGES if message_decoder(m) is None} == FALLBACK
    # the rig's own messages all take the numpy path
    rig = [m for f, m in MESSAGES if f == DEFAULT_DBC.name]
    assert rig and all(message_decoder(m) is not None for m in rig)


@pytest.mark.parametrize(("dbc", "msg"), [pytest.param(f, m, id=f"{f}:{m.name}")
                                          for f, m in MESSAGES if m.name not in FALLBACK])
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_numpy_decode_equals_cantools_bit_for_bit(dbc: str, msg: object,
                                                  data: st.DataObject) -> None:
    m: cantools.database.Message = msg  # type: ignore[assignment]
    payloads = data.draw(st.lists(st.binary(min_size=m.length, max_size=m.length),
                                  min_size=1, max_size=40))
    # the extremes of every bit pattern too: all zeros, all ones, sign bits alone
    payloads += [b"\x00" * m.length, b"\xff" * m.length, b"\x80" * m.length,
                 b"\x7f" * m.length]
    dec = message_decoder(m)
    assert dec is not None and dec.signals == tuple(s.name for s in m.signals)
    got = dec.decode_bytes(payloads)
    assert got.shape == (len(m.signals), len(payloads)) and got.dtype == np.float64
    reader = counter_reader(m, "counter" if "counter" in dec.signals else None)
    assert reader is not None
    for j, p in enumerate(payloads):
        ref = m.decode(p, decode_choices=False)
        want = np.array([float(ref[s]) for s in dec.signals])  # type: ignore[arg-type, index]
        # bit-identical, NaN-free: the same IEEE operations as cantools'
        assert got[:, j].tobytes() == want.tobytes(), (m.name, p.hex())
        if "counter" in dec.signals:
            assert reader(p) == {"counter": ref["counter"]}  # type: ignore[index]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 2**64 - 1), max_size=50))
def test_packed_varints_round_trip_and_match_protobuf(values: list[int]) -> None:
    body = batch.pack_varints(np.array(values, dtype=np.uint64))
    assert batch.unpack_varints(body).tolist() == values
    assert b"".join(varint(v) for v in values) == body
    small = [v & 0xFFFFFFFF for v in values]
    # the bytes protobuf itself writes for the packed uint32 field ID (4) of a raw batch
    m = RAW_CLS()
    m.ID.extend(small)
    want = m.SerializeToString()
    got = batch.small_varints(small)
    assert want == (b"\x22" + varint(len(got)) + got if small else b"")
    assert batch.pack_varints(np.array(small, dtype=np.uint64)) == got


def test_batches_parse_with_the_protobuf_package() -> None:
    raw_cls = RAW_CLS
    t = [1_700_000_000_999_999_999, 1_700_000_001_000_000_000, 1_700_000_001_000_000_007]
    data = [b"\x01\x02", b"", bytes(range(12))]
    t0, payload = batch.encode_raw_batch(t, [0x110, 0x1ABCDEF0, 0x7FF], [2, 0, 9],
                                         [len(x) for x in data], b"".join(data),
                                         {"IDE": [False, True, False], "EDL": [0, 0, 1],
                                          "Tx": [0, 1, 0]}, "can1")
    m = raw_cls.FromString(payload)
    assert t0 == t[0] and m.timestamp.seconds * 10**9 + m.timestamp.nanos == t[0]
    assert [t0 + o for o in m.t_offset_ns] == t
    assert list(m.ID) == [0x110, 0x1ABCDEF0, 0x7FF] and list(m.DLC) == [2, 0, 9]
    assert list(m.DataLength) == [2, 0, 12] and bytes(m.DataBytes) == b"".join(data)
    assert list(m.IDE) == [False, True, False] and list(m.EDL) == [False, False, True]
    assert list(m.Dir) == [0, 1, 0] and list(m.RTR) == [] and m.BusChannel == "can1"
    back = batch.decode_raw_batch(payload)
    assert back.t_ns.tolist() == t and back.flags["RTR"].tolist() == [False] * 3
    spec = schemas.SignalSpec("S", ("a", "counter"), ("V", ""))
    cls = schemas.message_class("rigtwin.signalbatch.S",
                                schemas.descriptor_set(batch.sample_batch_file(spec)))
    origin = 1_700_000_000_000_000_000
    ts = np.array([origin + 5, origin + 3_600_000_000_001, origin - 7])
    rx = ts + np.array([100, 0, 2**40])
    vals = np.array([[1.5, -0.0, np.inf], [3.0, 4.0, 255.0]])
    t0, payload = batch.encode_sample_batch(ts, rx, vals, origin)
    m = cls.FromString(payload)
    assert t0 == int(ts.min())
    assert list(m.a) == vals[0].tolist() and list(m.counter) == vals[1].tolist()
    assert list(m.rx_delay_ns) == [100, 0, 2**40]
    _spec, numbers = batch.signal_fields("rigtwin.signalbatch.S",
                                         schemas.descriptor_set(batch.sample_batch_file(spec)))
    back_s = batch.decode_sample_batch(payload, numbers)
    # exact ns back from seconds since the origin (an hour in, and before it)
    assert back_s.t_ns.tolist() == ts.tolist() and back_s.rx_t_ns.tolist() == rx.tolist()
    assert back_s.values.tobytes() == vals.tobytes()
    # another writer's bytes (upb: field order, unpacked is not used) read the same
    again = batch.decode_sample_batch(m.SerializeToString(), numbers)
    assert again.t_ns.tolist() == ts.tolist()
