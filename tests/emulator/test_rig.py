"""Rig emulator: frames decode (cantools) to what the plant produced, rates, counters, faults."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from daq.errors import ConfigError
from daq.schema import DEFAULT_DBC
from emulator.fixtures import foreign_rig
from emulator.physics.rig import RigPhysics
from emulator.rig import (
    FAULT_KINDS,
    UNKNOWN_IDS,
    EmulatorConfig,
    RigEmulator,
    ScheduledFrame,
    sample_rate_overrides,
)
from rigtwin.commands import emulate as emulate_cmd

SEED = 5
PRE, POST = 0.5, 1.5
DB = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
STRAIN, ACCEL, STATUS = (DB.get_message_by_name(n) for n in ("STRAIN", "ACCEL", "RIG_STATUS"))


@pytest.fixture(scope="module")
def clean() -> RigEmulator:
    emu = RigEmulator(None, EmulatorConfig("mass-release-2", seed=SEED, pre_s=PRE, post_s=POST))
    _ = emu.schedule
    return emu


@pytest.fixture(scope="module")
def faulty() -> RigEmulator:
    cfg = EmulatorConfig("mass-release-2", seed=SEED, pre_s=PRE, post_s=POST, faults=FAULT_KINDS)
    emu = RigEmulator(None, cfg)
    _ = emu.schedule
    return emu


def _of(emu: RigEmulator, msg: str) -> list[ScheduledFrame]:
    return [f for f in emu.schedule if f.message == msg and not f.fault]


def test_frames_decode_to_the_sensor_values_within_quantisation(clean: RigEmulator) -> None:
    for message in (STRAIN, ACCEL):
        frames = _of(clean, message.name)
        truth = clean.sensor_values[message.name]
        assert len(frames) == len(truth["t_s"])
        decoded = [DB.decode_message(f.arbitration_id, f.data, decode_choices=False)
                   for f in frames]  # fmt: skip
        for sig in message.signals:
            got = np.array([d[sig.name] for d in decoded], dtype=float)
            want = truth[sig.name]
            tol = sig.scale / 2 + 1e-9 if sig.name != "counter" else 0
            np.testing.assert_allclose(got, want, atol=tol, rtol=0, err_msg=sig.name)


def test_strain_is_a_linear_bridge_of_the_plant_twist(clean: RigEmulator) -> None:
    """Decoded mV = gain * twist(t - delay) + offset + noise, gain near the nominal mV/rad."""
    frames = _of(clean, "STRAIN")
    out = clean.truth["STRAIN"]
    decoded = [DB.decode_message(f.arbitration_id, f.data) for f in frames]
    nominal = clean.config.sensor.strain_gain_mv_per_rad
    for name, twist, g0 in zip(
        ("output_shaft_mV", "axle_left_mV", "axle_right_mV"),
        (out.twist_output_shaft_rad, out.twist_axle_left_rad, out.twist_axle_right_rad),
        nominal,
        strict=True,
    ):
        mv = np.array([d[name] for d in decoded])
        gain, offset = np.polyfit(twist, mv, 1)
        assert gain == pytest.approx(g0, rel=0.04)
        assert abs(offset) < 2.0
        resid = mv - (gain * twist + offset)
        assert resid.std() < 3 * clean.config.sensor.strain_noise_mv + 0.001
        assert np.ptp(mv) > 100 * resid.std()  # the signal is the plant, not noise


def test_rates_and_counters(clean: RigEmulator) -> None:
    for message, hz in ((STRAIN, 2000.0), (ACCEL, 2000.0), (STATUS, 50.0)):
        frames = _of(clean, message.name)
        t = np.array([f.t_s for f in frames])
        assert len(frames) == round((PRE + POST) * hz) + 1
        np.testing.assert_allclose(np.diff(t), 1 / hz, rtol=1e-9)
        counters = np.array([DB.decode_message(f.arbitration_id, f.data)["counter"]
                             for f in frames])  # fmt: skip
        assert np.all(np.diff(counters) % 256 == 1)
        assert all(len(f.data) == message.length for f in frames)


def test_release_marks(clean: RigEmulator) -> None:
    status = [(f.t_s, DB.decode_message(f.arbitration_id, f.data, decode_choices=False))
              for f in _of(clean, "RIG_STATUS")]  # fmt: skip
    for t, d in status:
        holding = t < 0
        assert d["magnet_left"] == d["magnet_right"] == int(holding)
        assert d["test_state"] == (2 if holding else 3)
        assert d["mass_left_kg"] == pytest.approx(20.0)
        assert d["arm_length_m"] == pytest.approx(clean.plant.arm_length_m, abs=0.0025)
    assert any(t == 0.0 and d["magnet_left"] == 0 for t, d in status)  # edge exactly at release
    acc = [(f.t_s, DB.decode_message(f.arbitration_id, f.data)) for f in _of(clean, "ACCEL")]
    before = max(abs(d["bar_left_m_per_s2"]) for t, d in acc if t < 0)
    first_after = next(d for t, d in acc if t > 0)
    assert before < 10.0  # only noise while the magnets hold
    assert abs(first_after["bar_left_m_per_s2"]) > 50.0  # spike within one sample


def test_impacts_ring_the_pinion_accelerometer(clean: RigEmulator) -> None:
    out = clean.truth["ACCEL"]
    vals = clean.sensor_values["ACCEL"]
    t = vals["t_s"]
    first = min(i.t_s for i in out.impacts)
    # ring amplitude = 3000 s^-1 x closing speed: 1 cm/s rings at 30 m/s^2, 100 x the noise
    strong = min(i.t_s for i in out.impacts if abs(i.rel_velocity_m_per_s) > 0.01)
    quiet = (t > 0.01) & (t < first - 0.005)
    after = (t > strong) & (t < strong + 0.01)
    resid = vals["pinion_tangential_m_per_s2"] - out.pinion_tangential_accel_m_per_s2
    assert np.abs(resid[after]).max() > 10 * resid[quiet].std()


def test_faults_are_injected_and_reported(clean: RigEmulator, faulty: RigEmulator) -> None:
    kinds = [f.kind for f in faulty.faults]
    assert sorted(kinds) == sorted(FAULT_KINDS)
    by = {f.kind: f for f in faulty.faults}
    # drop: 5 STRAIN frames missing, with the counters the report names
    clean_strain = _of(clean, "STRAIN")
    faulty_strain = _of(faulty, "STRAIN")
    assert len(clean_strain) - len(faulty_strain) == by["drop"].expected_dropped == 5
    sent = {f.data for f in faulty_strain}
    missing = [f for f in clean_strain if f.data not in sent]
    assert len(missing) == 5 and missing[0].t_s == by["drop"].t_s
    # unknown ids: not in the DBC, all listed
    unknown = [f for f in faulty.schedule if f.fault == "unknown-burst"]
    assert len(unknown) == by["unknown-burst"].expected_unknown == 20
    known = {m.frame_id for m in DB.messages}
    assert all(f.arbitration_id in UNKNOWN_IDS and f.arbitration_id not in known for f in unknown)
    # bad DLC: one ACCEL frame shorter than the DBC length
    short = [f for f in faulty.schedule if f.arbitration_id == ACCEL.frame_id
             and len(f.data) != ACCEL.length]  # fmt: skip
    assert len(short) == by["bad-dlc"].expected_bad_length == 1
    # counter jump: exactly one step of 1 + jump in the ACCEL counter
    acc = [f for f in faulty.schedule if f.message == "ACCEL" and len(f.data) == ACCEL.length]
    steps = np.diff([f.data[6] for f in acc]) % 256
    jump = faulty.config.counter_jump
    assert by["counter-jump"].expected_dropped == 0 and by["counter-jump"].expected_resets == 1
    assert sorted(set(steps.tolist())) == [1, jump + 1] and list(steps).count(jump + 1) == 1
    # frames outside the faults are untouched
    assert len(_of(faulty, "RIG_STATUS")) == len(_of(clean, "RIG_STATUS"))


def test_seeded_and_reproducible(clean: RigEmulator) -> None:
    again = RigEmulator(None, clean.config)
    assert [f.data for f in again.schedule] == [f.data for f in clean.schedule]
    cfg = EmulatorConfig("mass-release-2", seed=SEED + 1, pre_s=PRE, post_s=POST)
    other = RigEmulator(None, cfg)
    assert [f.data for f in other.schedule[:200]] != [f.data for f in clean.schedule[:200]]


def test_real_time_run_on_a_virtual_bus(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = bus_pair
    cfg = EmulatorConfig("mass-release-1", seed=SEED, pre_s=0.2, post_s=0.5, faults=("drop",))
    with RigEmulator(tx, cfg) as emu:
        emu.start()
        report = emu.wait(timeout=30)
        emu.close()
    got = []
    while (m := rx.recv(0)) is not None:
        got.append(m)
    assert report.completed and len(got) == len(report.frames) == len(emu.schedule)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (f.arbitration_id, f.data) for f in emu.schedule
    ]
    # absolute scheduling: the last frame leaves 0.7 s after the first, not later
    span = got[-1].timestamp - got[0].timestamp
    assert 0.695 < span < 0.8  # late only by the (shared machine's) scheduling latency
    assert (report.release_t_ns - report.start_t_ns) / 1e9 == pytest.approx(0.2, abs=1e-6)
    assert report.send_error_max_s >= report.send_error_p99_s >= report.send_error_p50_s >= 0
    assert report.expected_dropped() == {"STRAIN": 5}


def test_rate_scale_slows_the_wire_not_the_samples(
    bus_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    tx, rx = bus_pair
    base = EmulatorConfig("mass-release-1", seed=SEED, pre_s=0.1, post_s=0.15)
    slow = EmulatorConfig("mass-release-1", seed=SEED, pre_s=0.1, post_s=0.15, rate_scale=0.5)
    with RigEmulator(tx, slow) as emu:
        report = emu.run()
    got = []
    while (m := rx.recv(0)) is not None:
        got.append(m)
    assert 0.495 < got[-1].timestamp - got[0].timestamp < 0.6  # 0.25 s of test at half speed
    assert (report.end_t_ns - report.start_t_ns) / 1e9 == pytest.approx(0.5, abs=1e-6)
    fast = RigEmulator(None, base)
    assert [bytes(m.data) for m in got] == [f.data for f in fast.schedule]  # same samples
    assert report.completed
    assert sample_rate_overrides(0.5) == {"STRAIN": 1000.0, "ACCEL": 1000.0, "RIG_STATUS": 25.0}


def test_close_twice_and_stop_early(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, _ = bus_pair
    emu = RigEmulator(tx, EmulatorConfig("mass-release-1", seed=SEED, pre_s=0.5, post_s=1.5))
    emu.start()
    time.sleep(0.2)
    emu.close()
    emu.close()
    report = emu.wait(timeout=5)
    assert not report.completed and 0 < len(report.frames) < len(emu.schedule)


def test_bad_config() -> None:
    with pytest.raises(ConfigError, match="unknown fault"):
        EmulatorConfig(faults=("explode",))
    with pytest.raises(ConfigError, match="rate_scale"):
        EmulatorConfig(rate_scale=0)
    with pytest.raises(ConfigError, match="unknown experiment"):
        EmulatorConfig(experiment="nope")


def test_cli_emulate_json(capsys: pytest.CaptureFixture[str]) -> None:
    rc = emulate_cmd.main(["-i", "virtual", "-c", "cli-emu", "--experiment", "mass-release-1",
                           "--seed", str(SEED), "--pre", "0.1", "--post", "0.2",
                           "--fault", "unknown-burst", "--json"])  # fmt: skip
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames_sent"] == 2 * (0.3 * 2000 + 1) + (0.3 * 50 + 1) + 20
    assert [f["kind"] for f in s["faults"]] == ["unknown-burst"]
    with pytest.raises(SystemExit) as exc:  # a usage error, refused by argparse
        emulate_cmd.main(["-i", "virtual", "-c", "x", "--rate-scale", "-1"])
    assert exc.value.code == 2
    assert "argument --rate-scale" in capsys.readouterr().err


def test_plan_cache_round_trip(clean: RigEmulator, tmp_path: Path) -> None:
    cfg = dataclasses.replace(clean.config, cache_dir=tmp_path)
    first = RigEmulator(None, cfg)
    assert [f.data for f in first.schedule] == [f.data for f in clean.schedule]
    (entry,) = tmp_path.glob("plan-*.pickle")
    second = RigEmulator(None, cfg)
    second.plant = None  # type: ignore[assignment]  # a cache hit must not need the plant
    assert second.schedule == first.schedule and second.faults == first.faults
    np.testing.assert_array_equal(second.sensor_values["STRAIN"]["axle_left_mV"],
                                  first.sensor_values["STRAIN"]["axle_left_mV"])
    entry.write_bytes(b"damaged")
    third = RigEmulator(None, cfg)
    assert third.schedule == first.schedule  # re-simulated, not crashed


# -- a "foreign" rig (issue 14 fixture): the hidden truth matches what is emitted ------------------
@pytest.fixture(scope="module")
def foreign() -> RigEmulator:
    emu = RigEmulator(None, foreign_rig(pre_s=0.3, post_s=1.0))
    _ = emu.schedule
    return emu


@pytest.mark.parametrize("which", ["clean", "foreign"])
def test_truth_gauges_are_what_the_bridges_emit(which: str, request: pytest.FixtureRequest) -> None:
    emu: RigEmulator = request.getfixturevalue(which)
    truth = emu.ground_truth()
    out = emu.truth["STRAIN"]
    vals = emu.sensor_values["STRAIN"]
    for twist, g in zip((out.twist_output_shaft_rad, out.twist_axle_left_rad,
                         out.twist_axle_right_rad), truth.gauges, strict=True):
        gain, offset = np.polyfit(twist, vals[g.signal], 1)
        # noise 0.004 mV over ~2 mrad of twist and thousands of samples: far below 0.1 %
        assert gain == pytest.approx(g.gain_mv_per_rad, rel=1e-3)
        assert offset == pytest.approx(g.offset_mv, abs=0.01)
        assert np.sign(g.gain_mv_per_rad) == emu.config.sensor.bridge_sign[0]
    if which == "foreign":
        assert truth.plant.lash_deg["prop_joint"] == pytest.approx(1.5)
        assert all(g.gain_mv_per_rad < 0 for g in truth.gauges)
        assert truth.plant.seed == 3 and truth.plant.physics != RigPhysics()


def test_status_edge_leads_the_true_drop(foreign: RigEmulator) -> None:
    truth = foreign.ground_truth()
    assert truth.drop_t_s == pytest.approx(2.9e-3) and truth.status_edge_t_s == 0.0
    status = foreign.sensor_values["RIG_STATUS"]
    edge = status["t_s"][np.nonzero(np.diff(status["magnet_left"]))[0][0] + 1]
    assert edge == 0.0
    acc = foreign.sensor_values["ACCEL"]
    t, a = acc["t_s"], acc["bar_left_m_per_s2"]
    onset = truth.drop_t_s + truth.accel_delay_s  # the first sample that sees the drop
    quiet = t < onset
    assert np.abs(a[quiet]).max() < 6 * truth.accel_noise_m_per_s2 + 0.05
    first = np.nonzero(t >= onset)[0][0]
    assert abs(a[first]) > 50.0 and t[first] - onset < 1 / 2000.0


def test_cli_writes_the_truth_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "truth.json"
    args = ["-i", "virtual", "-c", "cli-truth", "--experiment", "mass-release-1", "--seed",
            str(SEED), "--pre", "0.1", "--post", "0.2", "--bridge-sign", "-1",
            "--status-lead-ms", "2.5", "--truth-json", str(path)]
    assert emulate_cmd.main(args) == 0
    d = json.loads(path.read_text())
    assert d["format"] == "rigtwin-emulator-truth/1" and d["seed"] == SEED
    assert d["drop_t_s"] == pytest.approx(2.5e-3)
    assert d["drop_t_ns"] - d["release_t_ns"] == 2_500_000
    assert all(g["gain_mv_per_rad"] < 0 for g in d["gauges"])
    assert d["plant"]["physics"]["roller_friction_nm"] > 0
    capsys.readouterr()
    assert emulate_cmd.main(args) == 1  # never overwritten without --force
    assert "truth.json" in capsys.readouterr().err
