"""Trigger logic on synthetic decoded samples: edges, thresholds, sources, windows, ring."""

from __future__ import annotations

import pytest

from daq.codec import DecodedSample
from daq.errors import ConfigError
from daq.trigger import PreTriggerRing, ReleaseDetector, TriggerConfig, TriggerController

MS = 1_000_000


def status(t_ns: int, left: int, right: int = 1) -> DecodedSample:
    return DecodedSample("RIG_STATUS", t_ns, t_ns + 50_000, 0,
                         {"magnet_left": left, "magnet_right": right, "test_state": 2})


def accel(t_ns: int, left: float, right: float = 0.0) -> DecodedSample:
    return DecodedSample("ACCEL", t_ns, t_ns + 50_000, 0,
                         {"bar_left_m_per_s2": left, "bar_right_m_per_s2": right,
                          "pinion_tangential_m_per_s2": 999.0})


def test_magnet_falling_edge_time_is_the_sample_time() -> None:
    det = ReleaseDetector(TriggerConfig())
    seq = [status(k * 20 * MS, 1) for k in range(5)]
    seq += [status(100 * MS + 7, 0), status(120 * MS, 0)]
    found = [d for s in seq for d in det.feed(s)]
    assert len(found) == 1
    assert found[0].kind == "release" and found[0].t_ns == 100 * MS + 7
    assert found[0].signal == "magnet_left"
    # a magnet that starts released is not a release; the right one falls later
    det2 = ReleaseDetector(TriggerConfig())
    seq2 = [status(0, 0, 1), status(20 * MS, 0, 1), status(40 * MS, 0, 0)]
    found2 = [d for s in seq2 for d in det2.feed(s)]
    assert [(d.signal, d.t_ns) for d in found2] == [("magnet_right", 40 * MS)]


def test_accel_threshold_with_hysteresis() -> None:
    det = ReleaseDetector(TriggerConfig(accel_threshold_m_per_s2=50.0))
    values = [0, 10, -49.9, -50.5, 80, 30, 24, 60, 0]  # re-arms below 25
    found = [d for k, v in enumerate(values) for d in det.feed(accel(k * MS, v))]
    assert [(d.t_ns, d.value) for d in found] == [(3 * MS, -50.5), (7 * MS, 60)]
    # the pinion channel is not a trigger channel even far above the threshold
    assert all(d.signal == "bar_left_m_per_s2" for d in found)


@pytest.mark.parametrize(("source", "expected_kind", "expected_t"), [
    ("any", "accel", 61 * MS),
    ("accel", "accel", 61 * MS),
    ("release", "release", 80 * MS),
])
def test_sources_whichever_first(source: str, expected_kind: str, expected_t: int) -> None:
    ctrl = TriggerController(TriggerConfig(source=source, pre_s=1.0, post_s=5.0))
    seq = [status(0, 1), status(20 * MS, 1), status(40 * MS, 1), status(60 * MS, 1)]
    seq += [accel(61 * MS, 200.0), status(80 * MS, 0), accel(82 * MS, 0.0)]
    fires = [f for s in seq if (f := ctrl.feed(s)[1]) is not None]
    assert len(fires) == 1
    f = fires[0]
    assert f.detection.kind == expected_kind and f.t_ns == expected_t
    assert f.window_start_ns == expected_t - 1_000 * MS
    assert f.window_end_ns == expected_t + 5_000 * MS


def test_window_and_rearm_and_max_triggers() -> None:
    ctrl = TriggerController(TriggerConfig(source="release", post_s=0.5, max_triggers=2))
    t = 0
    fires = []

    def drop_cycle() -> None:
        nonlocal t
        for v in (1, 1, 0, 0):
            t += 20 * MS
            f = ctrl.feed(status(t, v))[1]
            if f:
                fires.append(f)

    drop_cycle()
    assert len(fires) == 1 and ctrl.active is not None
    drop_cycle()  # a second release inside the post window is not a new trigger
    assert len(fires) == 1
    assert ctrl.window_done(fires[0].window_end_ns - 1) is None
    assert ctrl.window_done(fires[0].window_end_ns) is fires[0]
    assert not ctrl.finished
    drop_cycle()
    assert len(fires) == 2 and fires[1].index == 1
    ctrl.window_done(fires[1].window_end_ns)
    assert ctrl.finished
    drop_cycle()
    assert len(fires) == 2


def test_pre_trigger_ring_keeps_at_least_pre() -> None:
    ring: PreTriggerRing[int] = PreTriggerRing(keep_ns=1000 * MS, margin_ns=10 * MS)
    for k in range(5000):  # 5 s at 1 kHz
        ring.append(k * MS, k)
    oldest = ring.oldest_ns()
    assert oldest is not None and 4999 * MS - oldest >= 1000 * MS
    assert len(ring) <= 1012
    kept = list(ring.drain(3999 * MS))
    assert kept == list(range(3999, 5000)) and len(ring) == 0


def test_config_validation() -> None:
    for kwargs in ({"source": "magnet"}, {"mode": "burst"}, {"pre_s": -1.0},
                   {"post_s": 0.0}, {"accel_threshold_m_per_s2": 0.0}, {"max_triggers": 0}):
        with pytest.raises(ConfigError):
            TriggerConfig(**kwargs)  # type: ignore[arg-type]
    cfg = TriggerConfig(pre_s=0.25, post_s=1.5)
    assert cfg.pre_ns == 250 * MS and cfg.post_ns == 1500 * MS
