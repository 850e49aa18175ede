"""Issue 14: the analysis on a rig that is not ours, against the emulator's hidden truth.

The recording is :func:`emulator.fixtures.foreign_rig` (the emulator's own plant, not the
twin): bridges wired the other way (negative gains), the status edge 2.9 ms before the drop,
accelerometer noise 0.15 m/s^2, an extra 1.5 deg propeller-joint lash, roller friction, on a
seeded rig. Every reference is the emulator's truth (drop instant, gauge gains, plant twist,
open intervals of the clearances, plant modes), never a figure the analysis printed.
"""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest

from daq.recorder import Recorder, TestMetadata
from emulator.fixtures import foreign_rig
from emulator.rig import EmulatorConfig, RigEmulator
from emulator.truth import EmulatorTruth
from rigtwin.commands.replay import provenance_lines
from twin.analysis.comparison import CycleFit
from twin.analysis.measured import MeasuredTest, SignalBlock, load_measured
from twin.analysis.metrics import MODE_BAND, flat_stretches, per_cycle
from twin.analysis.release import accel_onsets_ns, estimate_release
from twin.analysis.replay import run_against_twin
from twin.analysis.rigfile import GaugeCalibration
from twin.analysis.testrun import TWIST_CHANNELS
from twin.analysis.testrun import TestRun as Run
from twin.live.online import OnlineConfig, OnlineTwin, replay_online

T0_S = 1_700_000_000  # epoch of the emulator's t = 0 (the status edge) in the recording
PERIOD_NS = 500_000  # 2 kHz


@pytest.fixture(scope="module")
def emu() -> RigEmulator:
    e = RigEmulator(None, foreign_rig(pre_s=0.5, post_s=1.5))
    _ = e.schedule
    return e


@pytest.fixture(scope="module")
def truth(emu: RigEmulator) -> EmulatorTruth:
    return emu.ground_truth()


@pytest.fixture(scope="module")
def measured(emu: RigEmulator, tmp_path_factory: pytest.TempPathFactory) -> MeasuredTest:
    path = tmp_path_factory.mktemp("foreign14") / "foreign.mcap"
    with Recorder(path, metadata=TestMetadata(test_id=14, experiment="mass-release-2"),
                  fsync=False) as rec:
        for f in emu.schedule:
            rec.on_frame(can.Message(timestamp=T0_S + f.t_s, arbitration_id=f.arbitration_id,
                                     data=f.data, is_extended_id=False, channel="vcan0"))
    return load_measured(path)


@pytest.fixture(scope="module")
def known(measured: MeasuredTest, truth: EmulatorTruth) -> Run:
    """Replayed with a known (shunt) calibration: the rig's true gains and offsets."""
    gauges = {g.channel: GaugeCalibration(g.channel, g.gain_mv_per_rad, g.offset_mv, "shunt")
              for g in truth.gauges}
    return run_against_twin(measured, gauges=gauges)


@pytest.fixture(scope="module")
def load_step(measured: MeasuredTest) -> Run:
    """Replayed with nothing known: the load-step fallback."""
    return run_against_twin(measured)


# -- 1. release instant -------------------------------------------------------------------------
def test_release_is_the_accelerometer_onset_not_the_early_status_edge(
        measured: MeasuredTest, truth: EmulatorTruth) -> None:
    drop_ns = T0_S * 1_000_000_000 + round(truth.drop_t_s * 1e9)
    assert abs(measured.release_raw_t_ns - drop_ns) > 2_500_000  # the fixture's trap
    assert measured.release_method == "bar accelerometer onset"
    assert abs(measured.release_t_ns - drop_ns) <= 500_000
    # the stated uncertainty covers the error (up to the sensor's own delay) and is honest:
    # about half a sample, since the onset is only known to lie between two samples
    err = abs(measured.release_t_ns - drop_ns)
    assert 0.49 * PERIOD_NS <= measured.release_uncertainty_ns <= PERIOD_NS  # timestamps: float s
    assert err <= measured.release_uncertainty_ns + truth.accel_delay_s * 1e9 + 1000
    assert "bar accelerometer onset" in measured.provenance["release"]


def _acc(t_ns: np.ndarray, v: np.ndarray) -> dict[str, SignalBlock]:
    return {"ACCEL": SignalBlock("ACCEL", t_ns, {"bar_left_m_per_s2": v,
                                                  "bar_right_m_per_s2": v.copy()})}


def test_a_one_sample_spike_is_no_release_and_a_late_onset_is_found() -> None:
    rng = np.random.default_rng(14)
    t = np.arange(4000, dtype=np.int64) * PERIOD_NS
    v = 0.15 * rng.standard_normal(t.size)
    edge = int(t[2000])
    v[1990] += 80.0  # a corrupted sample 5 ms before the edge: one sample, no knock
    k = 2012  # the drop 6 ms after the status edge (an edge that leads)
    v[k:] += 150.0 * np.exp(-np.arange(t.size - k) / 6.0)
    r = estimate_release(_acc(t, v), edge)
    assert r.method == "bar accelerometer onset"
    assert r.t_ns == (t[k - 1] + t[k]) // 2
    assert r.uncertainty_ns == PERIOD_NS // 2  # both channels agree: half a sample
    assert set(accel_onsets_ns(_acc(t, v)["ACCEL"], edge)) == {"bar_left_m_per_s2",
                                                                "bar_right_m_per_s2"}
    # nothing seen: the status edge, with one status period of uncertainty
    quiet = estimate_release(_acc(t, 0.15 * rng.standard_normal(t.size)), edge)
    assert (quiet.t_ns, quiet.method, quiet.uncertainty_ns) == (edge, "status edge", 20_000_000)


# -- 2. gauge calibration -----------------------------------------------------------------------
def test_known_gauges_give_the_plants_twist_whatever_the_bridge_sign(
        emu: RigEmulator, known: Run, truth: EmulatorTruth) -> None:
    cal = known.calibration
    assert cal["info"]["model_dependent"] is False
    plant = emu.truth["STRAIN"]
    t_plant_ns = T0_S * 1_000_000_000 + np.round(emu.sensor_values["STRAIN"]["t_s"] * 1e9)
    for g in truth.gauges:
        got = cal["channels"][g.channel]["gain_mv_per_rad"]
        assert got < 0 and got == pytest.approx(g.gain_mv_per_rad, rel=0.02)
        ref = np.interp(known.t_ns, t_plant_ns, getattr(plant, f"twist_{g.channel}_rad"))
        meas = known.measured_rad[g.channel]
        # the calibrated twist is the plant's, positive under load, to 2 % of its motion
        # (the bridge delay of 0.17 ms on the fastest slope is well inside)
        assert np.nanmedian(meas[known.t_ns < known.release_t_ns]) > 0
        assert np.sqrt(np.nanmean((meas - ref) ** 2)) < 0.02 * np.ptp(ref)


def test_load_step_is_the_flagged_fallback(load_step: Run, truth: EmulatorTruth) -> None:
    info = load_step.calibration["info"]
    assert info["method"] == "load step" and info["model_dependent"] is True
    for g in truth.gauges:  # the sign is right even when the size carries the model's error
        assert load_step.calibration["channels"][g.channel]["gain_mv_per_rad"] < 0
    lines = provenance_lines(load_step.setup["provenance"], load_step.calibration,
                             load_step.setup["release"])
    assert any(line.startswith("calibration:") and "MODEL-DEPENDENT" in line for line in lines)
    assert any(line.startswith("release: bar accelerometer onset (±") for line in lines)


# -- 3. per-cycle figures: right or flagged ----------------------------------------------------
@pytest.mark.parametrize("which", ["known", "load_step"])
def test_per_cycle_figures_are_right_or_flagged(which: str, truth: EmulatorTruth,
                                                request: pytest.FixtureRequest) -> None:
    run: Run = request.getfixturevalue(which)
    fm = run.comparison.first_mode
    assert fm is not None and fm.measured is not None
    fit = fm.measured
    used = [hz for hz, lash, out in zip(fit.half_cycle_hz, fit.half_cycle_in_lash,
                                        fit.half_cycle_excluded, strict=True)
            if not (lash or out)]
    # the recording re-enters the lash on every swing: the 4 Hz wiggles inside the flat
    # stretches (issue 14) are never part of a result
    assert all(MODE_BAND[0] * fm.model_hz <= hz <= MODE_BAND[1] * fm.model_hz for hz in used)
    if fit.valid:
        assert fit.mean_damping_ratio >= 0
        # the plant's first mode (undamped, lashes closed) to 25 %: friction and the
        # stiffening tyre shift a single clunking swing, not by 2x
        assert fit.natural_hz == pytest.approx(truth.plant.modes_hz[0], rel=0.25)
    else:
        assert fit.invalid_reasons and all(isinstance(r, str) and r for r in fit.invalid_reasons)
    back = CycleFit.from_dict(run.comparison.to_dict()["first_mode"]["measured"])
    assert back.invalid_reasons == fit.invalid_reasons  # the record carries the reasons


def test_impossible_figures_are_flagged() -> None:
    t = np.arange(0, 4.0, 1 / 2000.0)
    growing = np.exp(0.3 * t) * np.cos(2 * math.pi * 1.4 * t)
    fit = per_cycle(t, growing, lowpass_hz=None, model_hz=1.4)
    assert any("negative damping" in r for r in fit["invalid_reasons"])
    far = np.exp(-0.5 * t) * np.cos(2 * math.pi * 4.3 * t)  # 3x the model's mode
    fit = per_cycle(t, far, lowpass_hz=None, model_hz=1.4)
    assert math.isnan(fit["mean_hz"]) and fit["invalid_reasons"]
    assert all(fit["half_cycle_excluded"])
    # a clean damped mode: the exact closed form, no flag
    zeta, fn = 0.1, 1.4
    wd = 2 * math.pi * fn * math.sqrt(1 - zeta**2)
    clean = np.exp(-zeta * 2 * math.pi * fn * t) * np.cos(wd * t)
    fit = per_cycle(t, clean, lowpass_hz=None, model_hz=fn)
    assert fit["invalid_reasons"] == [] and fit["mean_damping_ratio"] == pytest.approx(zeta,
                                                                                        rel=0.02)


# -- 4. lash crossings ----------------------------------------------------------------------------
def _truth_stretches(intervals: tuple[tuple[float, float | None], ...], merge_s: float
                     ) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in intervals:
        end = math.inf if b is None else b
        if out and a - out[-1][1] <= merge_s:
            out[-1] = (out[-1][0], end)
        else:
            out.append((a, end))
    return out


def test_each_counted_crossing_is_a_real_one(known: Run, truth: EmulatorTruth) -> None:
    lash = known.comparison.lash
    assert lash is not None and lash.measured is not None
    drop_s = truth.drop_t_s - (known.release_t_ns - T0_S * 1_000_000_000) * 1e-9
    for element in ("parking_pawl", "final_drive"):
        # the plant's open stretches, bounces within 20 ms merged, shifted to release time
        real = [(a + drop_s, b + drop_s) for a, b in
                _truth_stretches(truth.plant.open_intervals_s[element], 0.02)]
        real = [iv for iv in real if iv[0] < known.t_ns.size / 2000.0]
        found = lash.measured.intervals_s[element]
        assert len(found) == len(real) and lash.measured.count[element] == 2 * len(real)
        for (a, b), (ra, rb) in zip(found, real, strict=True):
            assert a < rb and b > ra  # overlaps the real open stretch
        # the long first stretch carries the lash: its length to 10 % of the plant's
        d = lash.measured.durations_s[element][0]
        assert d == pytest.approx(real[0][1] - real[0][0], rel=0.1)


def test_noise_at_the_band_edge_makes_one_passage() -> None:
    t = np.arange(0, 1.0, 1 / 2000.0)
    rng = np.random.default_rng(3)
    x = np.where((t > 0.3) & (t < 0.6), 0.0, 1.0)
    x[(t > 0.42) & (t < 0.47)] = 0.15  # hovers just above the 0.12 band for 50 ms
    x = x + 0.01 * rng.standard_normal(t.size)
    runs = flat_stretches(t, [x], [1.0], merge_s=0.005)
    assert len(runs) == 1
    assert t[runs[0][0]] == pytest.approx(0.3, abs=0.005)
    assert t[runs[0][1] - 1] == pytest.approx(0.6, abs=0.005)


def test_every_twist_channel_is_in_the_run(known: Run) -> None:
    assert set(TWIST_CHANNELS) <= set(known.measured_rad)
    assert Path(known.source).name == "foreign.mcap"


# -- 6. rocking on the emulator's own rig (hands push smoothly, gauges clip) --------------------
def test_rocking_on_the_emulators_rig_finds_the_rest_and_the_cycles(
        tmp_path: Path) -> None:
    emu = RigEmulator(None, EmulatorConfig(experiment="rocking", seed=4, pre_s=2.8, post_s=0.6))
    path = tmp_path / "rocking.mcap"
    with Recorder(path, metadata=TestMetadata(test_id=3, experiment="rocking"),
                  fsync=False) as rec:
        for f in emu.schedule:
            rec.on_frame(can.Message(timestamp=T0_S + f.t_s, arbitration_id=f.arbitration_id,
                                     data=f.data, is_extended_id=False, channel="vcan0"))
    twin = OnlineTwin(config=OnlineConfig(experiment="rocking", duration_s=0.5))
    replay_online(path, twin)
    assert twin.errors == []  # the rest before the smooth hands-on is found
    (test,) = twin.tests
    fit = test.rocking
    assert fit is not None
    # the emulator's hands: its cycle count and frequency (the growing first hump counts)
    assert fit["rock_cycles"] == emu.test.rocking_cycles == 3
    assert fit["rock_frequency_hz"] == pytest.approx(emu.test.rocking_frequency_hz, rel=0.03)
