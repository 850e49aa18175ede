"""Codec: decoding against cantools, counters/gaps/wraps, unknown ids, bad lengths, timing."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from daq.codec import Codec, load_dbc, parse_sample_rates
from daq.errors import ConfigError, DbcError
from daq.schema import DEFAULT_DBC

MakeFrame = Callable[..., can.Message]

T_NS = 500_000  # 2 kHz
T0_NS = 1_700_000_000_000_000_000


def _feed(codec: Codec, make_frame: MakeFrame, name: str, idx: list[int],
          rx_ns: list[int]) -> list:
    """(sample, event or None) per frame; a frame never brings more than one event here."""
    out = []
    for i, t in zip(idx, rx_ns, strict=True):
        m = make_frame(name, 0.0, i)
        sample, events = codec.decode(m.arbitration_id, bytes(m.data), t)
        assert len(events) <= 1, events
        out.append((sample, events[0] if events else None))
    return out


def test_dbc_loads_strict_with_rates() -> None:
    codec = Codec()
    assert codec.messages["STRAIN"].sample_rate_hz == 2000.0
    assert codec.messages["ACCEL"].sample_rate_hz == 2000.0
    assert codec.messages["RIG_STATUS"].sample_rate_hz == 50.0
    assert codec.messages["STRAIN"].frame_id == 0x110
    assert codec.messages["ACCEL"].units["bar_left_m_per_s2"] == "m/s^2"
    assert codec.messages["STRAIN"].counter_signal == "counter"


def test_bad_dbc_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "broken.dbc"
    text = DEFAULT_DBC.read_text().replace(" SG_ axle_left_mV : 16|16@1-",
                                           " SG_ axle_left_mV : 8|16@1-")  # overlaps in strict
    bad.write_text(text)
    with pytest.raises(DbcError, match=r"broken\.dbc"):
        load_dbc(bad)
    with pytest.raises(DbcError, match="not found"):
        Codec(tmp_path / "missing.dbc")
    garbage = tmp_path / "garbage.dbc"
    garbage.write_text("BO_ this is not a dbc\n")
    with pytest.raises(DbcError, match=r"garbage\.dbc"):
        load_dbc(garbage)


def test_values_equal_cantools_decode(make_frame: MakeFrame,
                                      db: cantools.database.can.Database) -> None:
    codec = Codec()
    rng = np.random.default_rng(1)
    for name in ("STRAIN", "ACCEL", "RIG_STATUS"):
        msg = db.get_message_by_name(name)
        for k in range(20):
            vals = {s.name: (int(rng.integers(0, 2)) if s.length == 1 else
                             round(float(rng.uniform(s.minimum or 0, s.maximum or 1)), 2))
                    for s in msg.signals}
            vals["counter"] = k
            data = msg.encode(vals)
            sample, evs = codec.decode(msg.frame_id, data, T0_NS + k * 10**6)
            assert evs == () and sample is not None
            assert sample.message == name and sample.counter == k
            ref = msg.decode(data, decode_choices=False)
            assert sample.values == ref
            for s in msg.signals:  # physical within one LSB of what was encoded
                assert abs(sample.values[s.name] - vals[s.name]) <= s.scale / 2 + 1e-9


def test_counter_wrap_is_not_a_gap(make_frame: MakeFrame) -> None:
    codec = Codec()
    n = 700
    res = _feed(codec, make_frame, "STRAIN", list(range(n)),
                [T0_NS + i * T_NS for i in range(n)])
    assert all(ev is None for _, ev in res)
    st = codec.stats()
    assert st.dropped["STRAIN"] == 0 and st.frames["STRAIN"] == n


def test_gap_counts_dropped_frames(make_frame: MakeFrame) -> None:
    codec = Codec()
    idx = [i for i in range(600) if i not in (10, 11, 12, 254, 255, 256)]
    res = _feed(codec, make_frame, "STRAIN", idx, [T0_NS + i * T_NS for i in idx])
    gaps = [ev for _, ev in res if ev is not None]
    assert [g.data["dropped"] for g in gaps] == [3, 3]
    assert gaps[1].data["from_counter"] == 253 and gaps[1].data["to_counter"] == 1
    assert codec.stats().dropped == {"STRAIN": 6, "ACCEL": 0, "RIG_STATUS": 0}
    assert codec.stats().gaps["STRAIN"] == 2


@pytest.mark.parametrize("lost", [255, 256, 257, 600, 1000])
def test_multi_wrap_gap_resolved_from_timestamps(make_frame: MakeFrame, lost: int) -> None:
    codec = Codec()
    idx = list(range(20)) + list(range(20 + lost, 60 + lost))
    # jitter up to 0.3 sample must not change the resolved count
    rng = np.random.default_rng(lost)
    rx = [T0_NS + i * T_NS + int(rng.uniform(0, 0.3 * T_NS)) for i in idx]
    res = _feed(codec, make_frame, "STRAIN", idx, rx)
    assert codec.stats().dropped["STRAIN"] == lost
    # sample times continue on the true grid after the gap
    s_last = res[-1][0]
    assert abs(s_last.t_ns - (T0_NS + idx[-1] * T_NS)) < 0.35 * T_NS


@pytest.mark.parametrize("stall_periods", [150, 240])
def test_late_burst_after_a_stall_is_not_a_gap(make_frame: MakeFrame,
                                               stall_periods: int) -> None:
    """A host stall shorter than one counter wrap: frames arrive late in a burst, none lost."""
    codec = Codec()
    n = 800
    stall_at = 100
    rx = []
    for i in range(n):
        t = T0_NS + i * T_NS + 30_000
        if stall_at <= i < stall_at + stall_periods:  # queued, delivered at the stall's end
            t = T0_NS + (stall_at + stall_periods) * T_NS + 30_000 + (i - stall_at) * 1_000
        rx.append(t)
    res = _feed(codec, make_frame, "STRAIN", list(range(n)), rx)
    assert codec.stats().dropped["STRAIN"] == 0
    assert all(ev is None for _, ev in res)
    t = np.array([s.t_ns for s, _ in res])
    true = T0_NS + 30_000 + np.arange(n) * T_NS
    # the late frames are put back on the sample grid (up to the anchor's 100 ppm creep)
    assert np.abs(t - true).max() < 0.03 * T_NS


def test_repeated_counter_is_flagged_not_dropped(make_frame: MakeFrame) -> None:
    codec = Codec()
    idx = [0, 1, 2, 2, 3, 4]
    res = _feed(codec, make_frame, "STRAIN", idx, [T0_NS + k * T_NS for k in range(6)])
    evs = [ev for _, ev in res if ev is not None]
    assert len(evs) == 1 and evs[0].data["repeated"] is True
    st = codec.stats()
    assert st.dropped["STRAIN"] == 0 and st.repeats["STRAIN"] == 1


def test_unknown_id_counted_never_fatal() -> None:
    codec = Codec()
    events = []
    for k in range(50):
        sample, evs = codec.decode(0x7AB, b"\x01\x02", T0_NS + k * 1_000_000)
        assert sample is None
        events.extend(evs)
    sample, evs = codec.decode(0x7AB, b"\x01\x02", T0_NS + 2_000_000_000)
    events.extend(evs)
    st = codec.stats()
    assert st.unknown_ids == {0x7AB: 51} and st.unknown_total == 51
    got = [e for e in events if e is not None]
    # rate-limited: first one, then one after the 1 s hold-off, carrying the running count
    assert [e.data["count"] for e in got] == [1, 51]
    assert got[0].kind == "unknown_id" and "0x7AB" in got[0].detail
    # an extended id with the same number is a different frame
    assert codec.decode(0x110, b"\x00" * 8, T0_NS, is_extended=True)[0] is None


def test_wrong_length_counted_and_not_decoded(make_frame: MakeFrame) -> None:
    codec = Codec()
    m = make_frame("ACCEL", 0.0, 3)
    sample, (ev,) = codec.decode(m.arbitration_id, bytes(m.data[:6]), T0_NS)
    assert sample is None
    assert ev.kind == "bad_length" and ev.source == "ACCEL" and ev.data["length"] == 6
    sample, _ = codec.decode(m.arbitration_id, bytes(m.data) + b"\x00", T0_NS + 1)
    assert sample is None
    assert codec.stats().bad_lengths == {0x120: 2}
    assert codec.stats().frames["ACCEL"] == 0


def test_jitter_does_not_bend_sample_times(make_frame: MakeFrame) -> None:
    """True sample grid + latency 80 µs + jitter U(0, 400 µs): times stay on the grid."""
    codec = Codec()
    n = 6000
    rng = np.random.default_rng(7)
    latency = 80_000
    jitter = rng.uniform(0, 400_000, n).astype(np.int64)
    rx = [T0_NS + i * T_NS + latency + int(j) for i, j in enumerate(jitter)]
    res = _feed(codec, make_frame, "STRAIN", list(range(n)), rx)
    t = np.array([s.t_ns for s, _ in res], dtype=np.int64)
    true = T0_NS + latency + np.arange(n, dtype=np.int64) * T_NS
    err = t - true
    naive = np.array(rx) - true
    assert np.ptp(naive) > 350_000  # the receive times are badly jittered...
    # ...the sample times are not: after the anchor settled, within 5 % of a sample period of
    # the true grid (the anchor's drift allowance of 100 ppm sets this floor)
    assert np.abs(err[200:]).max() < 25_000
    assert np.abs(err[200:]).mean() < 10_000
    steps = np.diff(t[200:])
    assert np.all(steps > 0.95 * T_NS) and np.all(steps < 1.05 * T_NS)


def test_slow_node_clock_is_followed(make_frame: MakeFrame) -> None:
    """Node clock 100 ppm slow: the anchor creeps up with it instead of lagging behind."""
    codec = Codec()
    n = 40_000  # 20 s
    rng = np.random.default_rng(3)
    true_period = T_NS * (1 + 100e-6)
    rx = [T0_NS + round(i * true_period) + int(rng.uniform(0, 200_000)) for i in range(n)]
    res = _feed(codec, make_frame, "STRAIN", list(range(n)), rx)
    err = np.array([s.t_ns for s, _ in res]) - (T0_NS + np.arange(n) * true_period)
    assert np.abs(err[1000:]).max() < 60_000  # vs 2 ms of accumulated drift if not followed


@pytest.mark.parametrize("real_hz", [1000.0, 200.0, 2300.0])
def test_node_off_its_nominal_rate_is_measured_not_dropped(make_frame: MakeFrame,
                                                           real_hz: float) -> None:
    """DBC says 2 kHz, the node runs at real_hz (no --sample-rate): no false drops, a note,
    and sample times on the node's real grid once measured."""
    codec = Codec()
    n = 1500
    period = 1e9 / real_hz
    rng = np.random.default_rng(11)
    rx = [T0_NS + round(i * period) + int(rng.uniform(0, 0.2 * period)) for i in range(n)]
    res = _feed(codec, make_frame, "STRAIN", list(range(n)), rx)
    notes = [ev for _, ev in res if ev is not None]
    assert codec.stats().dropped["STRAIN"] == 0
    assert len(notes) == 1 and notes[0].kind == "note"
    assert notes[0].data["measured_hz"] == pytest.approx(real_hz, rel=0.01)
    assert codec.stats().rates_hz["STRAIN"] == pytest.approx(real_hz, rel=0.01)
    t = np.array([s.t_ns for s, _ in res[-500:]])
    true = T0_NS + np.arange(n - 500, n) * period
    assert np.abs((t - t[0]) - (true - true[0])).max() < 0.05 * period


def test_rate_override(make_frame: MakeFrame) -> None:
    codec = Codec(sample_rates_hz={"STRAIN": 200.0})
    period = 5_000_000
    idx = [0, 1, 2, 5, 6]  # 2 dropped
    res = _feed(codec, make_frame, "STRAIN", idx, [T0_NS + i * period + 1000 for i in idx])
    assert [s.t_ns - res[0][0].t_ns for s, _ in res] == [i * period for i in idx]
    assert codec.stats().dropped["STRAIN"] == 2
    with pytest.raises(ConfigError, match="NOPE"):
        Codec(sample_rates_hz={"NOPE": 10.0})
    with pytest.raises(ConfigError):
        Codec(sample_rates_hz={"STRAIN": 0.0})


def test_parse_sample_rates() -> None:
    assert parse_sample_rates(["STRAIN=200", "ACCEL=250.5"]) == {"STRAIN": 200.0,
                                                                "ACCEL": 250.5}
    for bad in ("STRAIN", "STRAIN=", "STRAIN=-1", "=3", "STRAIN=abc"):
        with pytest.raises(ConfigError, match="--sample-rate"):
            parse_sample_rates([bad])


def test_dbc_frame_budget_under_60_percent_of_1_mbit() -> None:
    """Worst-case stuffed bits of classic frames at the DBC rates (the budget in docs/daq.md)."""
    codec = Codec()
    total = 0.0
    for info in codec.messages.values():
        assert not info.is_extended and info.length <= 8
        stuffable = 34 + 8 * info.length  # SOF .. CRC of a standard data frame
        bits = stuffable + (stuffable - 1) // 4 + 13
        assert info.sample_rate_hz is not None
        total += bits * info.sample_rate_hz
    assert total == 4050 * 135  # all three are 8-byte frames: 135 bits each
    assert total / 1e6 <= 0.60
