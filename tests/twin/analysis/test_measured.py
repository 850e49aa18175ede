"""twin.analysis.measured: recordings into arrays, masses and arm from RIG_STATUS, the refined
release."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from daq.errors import RecordingError
from daq.mcapio import iter_samples
from twin.analysis.measured import (
    MeasurementError,
    SignalBlock,
    accel_onset_ns,
    load_measured,
    refine_release,
    strain_departure_ns,
)
from twin.errors import TwinError

RECORDINGS = Path(__file__).resolve().parents[3] / "recordings"
SAMPLES = {
    "mass-release-1": ("101", (5.0, 5.0)),
    "mass-release-2": ("102", (20.0, 20.0)),
    "rocking": ("103", (0.0, 0.0)),
}


@pytest.mark.parametrize("name", list(SAMPLES))
def test_sample_recording_loads(name: str) -> None:
    path = RECORDINGS / f"{name}.mcap"
    m = load_measured(path)
    test_id, masses = SAMPLES[name]
    assert m.experiment == name
    assert m.test_id == test_id
    assert m.masses_kg == masses
    assert m.arm_length_m == pytest.approx(0.6)
    strain = m.block("STRAIN")
    assert np.all(np.diff(strain.t_ns) > 0)
    # every decoded STRAIN sample is in the block, values in time order
    raw = sorted((s.t_ns, s.values["axle_left_mV"]) for s in iter_samples(path, ["STRAIN"]))
    assert strain.t_ns.size == len(raw)
    assert np.array_equal(strain.signal("axle_left_mV"), np.array([v for _, v in raw]))
    assert m.trigger_t_ns is not None
    assert m.release_method == "bar accelerometer onset"


@pytest.mark.parametrize("name", list(SAMPLES))
def test_release_lies_between_the_last_quiet_and_the_first_knocked_accel_sample(name: str) -> None:
    m = load_measured(RECORDINGS / f"{name}.mcap")
    acc = m.block("ACCEL")
    t = acc.t_ns
    # independent: the first sample-to-sample step of the bar accelerometers above 20 m/s^2
    # in the 25 ms before the status edge (the knock of the bar springing back)
    d = np.abs(np.diff(acc.signal("bar_left_m_per_s2")))
    win = (t[1:] >= m.release_raw_t_ns - 25_000_000) & (t[1:] <= m.release_raw_t_ns + 2_500_000)
    k = int(np.flatnonzero(win & (d > 20.0))[0]) + 1
    assert t[k - 1] < m.release_t_ns < t[k]
    # the emulator puts the release on a status tick: the raw edge is within one sample
    assert abs(m.release_t_ns - m.release_raw_t_ns) <= 500_000
    if name != "rocking":  # a load step: the strain departure agrees to a sample
        est = m.release_estimates_ns["strain departure"]
        assert abs(est - m.release_t_ns) <= 500_000


def _block(message: str, t_ns: np.ndarray, **values: np.ndarray) -> SignalBlock:
    return SignalBlock(message, t_ns.astype(np.int64), {k: np.asarray(v, float)
                                                       for k, v in values.items()})


def test_refined_release_recovers_a_release_the_status_edge_marks_late() -> None:
    rng = np.random.default_rng(4)
    true_ns = 10_000_123_456
    t = (np.arange(-4000, 4000) * 500_000 + 10_000_000_000).astype(np.int64)
    ts = (t - true_ns) * 1e-9
    knock = 120.0 * np.exp(-np.clip(ts, 0, None) / 1.5e-3) * (ts > 0)
    knock += 0.3 * rng.standard_normal(t.size)
    acc = _block("ACCEL", t, bar_left_m_per_s2=knock, bar_right_m_per_s2=knock)
    # strain leaves its level quadratically (constant initial acceleration of the twist)
    strain = 10.0 - np.where(ts > 0, 2e4 * ts**2, 0.0) + 0.004 * rng.standard_normal(t.size)
    st = _block("STRAIN", t, axle_left_mV=strain, axle_right_mV=strain, output_shaft_mV=strain)
    raw = true_ns + 17_000_000  # the 50 Hz edge, 17 ms late
    est, method, all_est = refine_release({"ACCEL": acc, "STRAIN": st}, raw)
    assert method == "bar accelerometer onset"
    assert abs(est - true_ns) <= 250_000  # half a sample
    assert all_est["status edge"] == raw
    s_est = strain_departure_ns(st, raw)
    assert s_est is not None and abs(s_est - true_ns) < 400_000
    # without accelerometers the strain departure is used
    est2, method2, _ = refine_release({"STRAIN": st}, raw)
    assert method2 == "strain departure" and est2 == s_est


def test_no_onset_keeps_the_status_edge() -> None:
    t = (np.arange(0, 2000) * 500_000).astype(np.int64)
    flat = np.zeros(t.size)
    acc = _block("ACCEL", t, bar_left_m_per_s2=flat, bar_right_m_per_s2=flat)
    assert accel_onset_ns(acc, int(t[1000])) is None
    est, method, _ = refine_release({"ACCEL": acc}, int(t[1000]))
    assert (est, method) == (int(t[1000]), "status edge")


# -- bad recordings ---------------------------------------------------------------------------


def _write(path: Path, samples: dict[str, list[tuple[int, dict[str, float]]]],
           events: Sequence[dict[str, object]] = (),
           metadata: dict[str, str] | None = None) -> Path:
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("sig", "jsonschema", b"{}")
        for msg, rows in samples.items():
            cid = w.register_channel(f"/signals/{msg}", "json", sid)
            for t, vals in rows:
                w.add_message(cid, t, json.dumps({"timestamp_ns": t, **vals}).encode(), t)
        eid = w.register_channel("/events", "json", sid)
        for ev in events:
            t = int(ev["timestamp_ns"])  # type: ignore[call-overload]
            w.add_message(eid, t, json.dumps(ev).encode(), t)
        if metadata is not None:
            w.add_metadata("rigtwin.test", metadata)
        w.finish()
    return path


def _status_rows(n: int, release_at: int) -> list[tuple[int, dict[str, float]]]:
    return [(k * 20_000_000, {"magnet_left": float(k < release_at),
                              "magnet_right": float(k < release_at), "test_state": 2.0,
                              "mass_left_kg": 7.0, "mass_right_kg": 8.0, "arm_length_m": 0.55})
            for k in range(n)]


def test_no_strain_is_named(tmp_path: Path) -> None:
    p = _write(tmp_path / "nostrain.mcap", {"RIG_STATUS": _status_rows(50, 25)})
    with pytest.raises(MeasurementError, match=r"nostrain\.mcap.*no STRAIN"):
        load_measured(p)


def _strain_rows(n: int) -> list[tuple[int, dict[str, float]]]:
    return [(k * 500_000, {"axle_left_mV": 1.0, "axle_right_mV": 1.0, "output_shaft_mV": 1.0})
            for k in range(n)]


def test_no_release_is_named(tmp_path: Path) -> None:
    status = [(t, dict(v, magnet_left=1.0, magnet_right=1.0)) for t, v in _status_rows(50, 99)]
    p = _write(tmp_path / "norelease.mcap", {"STRAIN": _strain_rows(2000), "RIG_STATUS": status})
    with pytest.raises(MeasurementError, match=r"norelease\.mcap: no release found"):
        load_measured(p)


def test_release_from_the_magnet_edge_and_masses_from_the_last_status_before_it(
        tmp_path: Path) -> None:
    p = _write(tmp_path / "edge.mcap", {"STRAIN": _strain_rows(2000),
                                        "RIG_STATUS": _status_rows(50, 25)},
               metadata={"test_id": "7", "experiment": "mass-release-1"})
    m = load_measured(p)
    assert m.release_raw_t_ns == 25 * 20_000_000
    assert m.masses_kg == (7.0, 8.0) and m.arm_length_m == 0.55
    assert m.test_id == "7" and m.experiment == "mass-release-1"
    assert m.trigger_t_ns is None


def test_masses_fall_back_to_metadata(tmp_path: Path) -> None:
    ev = [{"timestamp_ns": 500_000_000, "kind": "release", "source": "x"}]
    p = _write(tmp_path / "meta.mcap", {"STRAIN": _strain_rows(2000)}, ev,
               metadata={"test_id": "9", "mass_left_kg": "20", "mass_right_kg": "19.5"})
    m = load_measured(p)
    assert m.masses_kg == (20.0, 19.5)
    assert math.isnan(m.arm_length_m)
    assert m.experiment == "mass-release-2"  # guessed from the masses, no metadata name


def test_corrupt_and_missing_files_wrap_the_daq_error(tmp_path: Path) -> None:
    good = (RECORDINGS / "mass-release-1.mcap").read_bytes()
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(good[: len(good) // 2])
    with pytest.raises(MeasurementError, match=r"cut\.mcap") as info:
        load_measured(bad)
    assert isinstance(info.value.__cause__, RecordingError)
    assert isinstance(info.value, TwinError)
    with pytest.raises(MeasurementError, match=r"nothere\.mcap"):
        load_measured(tmp_path / "nothere.mcap")
