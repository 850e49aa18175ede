"""Counter anomalies told apart: drops, duplicates, reordering, resets and time gaps (codec,
recorder summary, ``info``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can
import pytest

from daq.codec import Codec, CodecEvent, DecodedSample
from daq.mcapinfo import read_info
from daq.mcapio import read_summary_metadata
from daq.recorder import Recorder
from daq.source import TIME_GAP

MakeFrame = Callable[..., can.Message]

T_NS = 500_000  # STRAIN at 2 kHz
T0_NS = 1_700_000_000_000_000_000
STALL_NS = 3_000_000_000


def _grid(idx: list[int]) -> list[int]:
    return [T0_NS + i * T_NS for i in idx]


def _silent_stall(n: int, at: int, stall_ns: int = STALL_NS) -> tuple[list[int], list[int]]:
    """The sender stops for ``stall_ns`` after frame ``at`` and resumes counting at +1."""
    return list(range(n)), [T0_NS + k * T_NS + (stall_ns if k > at else 0) for k in range(n)]


# name -> (counters, receive times, expected CodecStats.counters)
SCENARIOS: dict[str, tuple[list[int], list[int], dict[str, dict[str, int]]]] = {
    # one late frame 5 back, then the sequence carries on: was 255 "dropped"
    "step back by 5, late frame": (
        [*range(100), 95, *range(100, 300)], _grid(list(range(301))),
        {"reordered": {"STRAIN": 1}}),
    # the counter steps back by 5 and carries on from there: a reset, nothing lost
    "step back by 5, carries on": (
        [*range(100), *range(95, 300)], _grid(list(range(305))),
        {"counter_resets": {"STRAIN": 1}}),
    "6 real drops": (
        [i for i in range(600) if not 300 <= i < 306],
        _grid([i for i in range(600) if not 300 <= i < 306]), {"dropped": {"STRAIN": 6}}),
    "wrap 255 -> 0 (three times)": (list(range(800)), _grid(list(range(800))), {}),
    "reboot to 0 from 100 at normal timing": (
        [*range(100), *range(300)], _grid(list(range(400))), {"counter_resets": {"STRAIN": 1}}),
    "reboot to 0 from 200 at normal timing": (
        [*range(200), *range(300)], _grid(list(range(500))), {"counter_resets": {"STRAIN": 1}}),
    "3 s silent sender": (*_silent_stall(2000, 999), {"time_gaps": {"STRAIN": 1}}),
    "duplicate": ([0, 1, 2, 2, 3, 4], _grid(list(range(6))), {"duplicated": {"STRAIN": 1}}),
}


def _decode(codec: Codec, make_frame: MakeFrame, idx: list[int], rx_ns: list[int]
            ) -> tuple[list[DecodedSample], list[CodecEvent]]:
    samples, events = [], []
    for i, t in zip(idx, rx_ns, strict=True):
        m = make_frame("STRAIN", 0.0, i)
        s, evs = codec.decode(m.arbitration_id, bytes(m.data), t)
        assert s is not None
        samples.append(s)
        events.extend(evs)
    events.extend(codec.finish())
    return samples, events


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_each_anomaly_is_counted_as_its_own_kind(make_frame: MakeFrame, name: str) -> None:
    idx, rx, expected = SCENARIOS[name]
    codec = Codec()
    _, events = _decode(codec, make_frame, idx, rx)
    assert codec.stats().counters == expected
    assert sum(len(v) for v in expected.values()) == len(events)  # one event per anomaly


def test_a_silent_sender_is_one_time_gap_not_drops(make_frame: MakeFrame) -> None:
    """3 s without frames at 2 kHz, counter resumes at +1: was 5,888 'dropped'."""
    idx, rx = _silent_stall(2000, 999)
    codec = Codec()
    samples, events = _decode(codec, make_frame, idx, rx)
    (ev,) = events
    assert ev.data["reason"] == "time gap" and ev.data["dropped"] == 0
    assert ev.data["start_ns"] == rx[999] and ev.data["end_ns"] == rx[1000]
    assert ev.data["duration_s"] == pytest.approx(3.0005, abs=1e-9)
    assert ev.data["missing"] == round((rx[1000] - rx[999]) / T_NS) - 1 == 6000
    assert codec.stats().dropped_total == 0
    # the time axis carries on from the frame times: no sample put 3 s early
    err = [s.t_ns - t for s, t in zip(samples, rx, strict=True)]
    assert max(abs(e) for e in err) <= 0.05 * T_NS


def test_frames_lost_over_a_time_gap_are_counted_from_the_time(make_frame: MakeFrame) -> None:
    """3 s lost on the way while the sender kept counting: 6,000 dropped, in one time gap."""
    idx = [*range(1000), *range(7000, 8000)]
    codec = Codec()
    _, events = _decode(codec, make_frame, idx, _grid(idx))
    (ev,) = events
    assert ev.data["reason"] == "time gap" and ev.data["dropped"] == 5999 + 1
    assert codec.stats().counters == {"dropped": {"STRAIN": 6000}, "time_gaps": {"STRAIN": 1}}


def test_a_counter_jump_on_time_is_a_reset(make_frame: MakeFrame) -> None:
    """The emulator's counter-jump fault: +18 while frames keep their timing."""
    idx = [*range(100), *range(117, 300)]
    codec = Codec()
    samples, (ev,) = _decode(codec, make_frame, idx, _grid(list(range(len(idx)))))
    assert ev.data == {"reason": "counter reset", "dropped": 0, "from_counter": 99,
                       "to_counter": 117}
    # sample times keep the frame times across the reset
    assert samples[100].t_ns - samples[99].t_ns == T_NS


def test_reordered_frame_is_timed_at_its_own_slot(make_frame: MakeFrame) -> None:
    idx = [*range(100), 95, *range(100, 120)]
    codec = Codec()
    samples, (ev,) = _decode(codec, make_frame, idx, _grid(list(range(len(idx)))))
    assert ev.t_ns == T0_NS + 100 * T_NS and ev.data["counter"] == 95
    assert samples[100].t_ns == samples[95].t_ns  # it was sampled when 95 was due
    # the sequence is untouched: 100 follows 99 by one period although it came a period late
    assert abs(samples[101].t_ns - samples[99].t_ns - T_NS) < 0.01 * T_NS


def test_step_back_on_the_last_frame_is_reported_by_finish(make_frame: MakeFrame) -> None:
    codec = Codec()
    for i in [*range(50), 45]:
        m = make_frame("STRAIN", 0.0, i)
        codec.decode(m.arbitration_id, bytes(m.data), T0_NS + i * T_NS)
    (ev,) = codec.finish()
    assert ev.data["reordered"] is True and codec.finish() == []


def test_recorder_summary_and_info_show_the_kinds(tmp_path: Path,
                                                  make_frame: MakeFrame) -> None:
    """Reboot, late frame, 6 drops and a 3 s silence in one recording, fed to the Recorder."""
    counters = [*range(100), *range(300), 250, *range(300, 600)]  # reboot at 100, 250 late
    sent = [(c, T0_NS + k * T_NS + (STALL_NS if k > 550 else 0))  # then a 3 s silence
            for k, c in enumerate(counters)]
    idx, rx = zip(*(f for k, f in enumerate(sent) if not 500 <= k < 506), strict=True)  # 6 lost
    path = tmp_path / "anomalies.mcap"
    with Recorder(path) as rec:
        for c, t in zip(idx, rx, strict=True):
            rec.on_frame(make_frame("STRAIN", t / 1e9, c))
    summary = rec.close()
    expected = {"dropped": {"STRAIN": 6}, "reordered": {"STRAIN": 1},
                "counter_resets": {"STRAIN": 1}, "time_gaps": {"STRAIN": 1}}
    assert summary.counters == expected and summary.dropped_total == 6
    text = summary.format()
    assert "dropped frames: 6 (STRAIN 6)" in text
    assert "counters: reordered STRAIN 1; counter resets STRAIN 1; time gaps STRAIN 1" in text
    meta = read_summary_metadata(path)
    assert meta["dropped_total"] == "6"
    assert meta["counters"] == ('{"counter_resets": {"STRAIN": 1}, "reordered": {"STRAIN": 1}, '
                                '"time_gaps": {"STRAIN": 1}}')
    info = read_info(path)
    assert info.counters == expected and info.dropped_total == 6
    (gap,) = [g for g in info.gaps if g.kind == TIME_GAP]
    assert gap.duration_s == pytest.approx(3.0005, abs=2e-6)
