"""run_against_twin on the sample recordings: issue 4's acceptance, numbers recomputed here."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from twin.analysis import testrun
from twin.analysis.calibration import SensorMap, nominal_sensor_map
from twin.analysis.comparison import Comparison, LashComparison
from twin.analysis.measured import SignalBlock, load_measured, strain_limits
from twin.analysis.metrics import nrmse as nrmse_of
from twin.analysis.replay import angular_acceleration, run_against_twin, twin_setup
from twin.analysis.rigfile import shipped_rig
from twin.analysis.testrun import TWIST_CHANNELS
from twin.experiments.registry import build_experiment, static_equilibrium
from twin.model.system import System
from twin.powertrain.models import get_model
from twin.solvers.integrate import solve

RECORDINGS = Path(__file__).resolve().parents[3] / "recordings"
NAMES = ("mass-release-1", "mass-release-2", "rocking")
Runs = dict[str, testrun.TestRun]  # not named Test*: pytest would try to collect it


@pytest.fixture(scope="module")
def runs() -> Runs:
    return {n: run_against_twin(load_measured(RECORDINGS / f"{n}.mcap")) for n in NAMES}


@pytest.fixture(scope="module")
def rig() -> System:
    return get_model("rig")


def _first_mode_hz(system: System) -> float:
    """Lowest non-zero natural frequency with both lashes closed, straight from eigh."""
    w2 = scipy.linalg.eigh(system.contact_stiffness((1, 1)), system.inertia_kgm2,
                           eigvals_only=True)
    return float(np.sqrt(w2[w2 > 1e-6].min()) / (2 * math.pi))


@pytest.mark.parametrize("name", NAMES)
def test_arrays_share_the_measured_timestamps(runs: Runs, name: str) -> None:
    run = runs[name]
    m = load_measured(RECORDINGS / f"{name}.mcap")
    assert np.array_equal(run.t_ns, m.block("STRAIN").t_ns)
    assert np.array_equal(run.accel_t_ns, m.block("ACCEL").t_ns)
    n = run.t_ns.size
    for d in (run.measured_mv, run.measured_rad, run.simulated_rad):
        assert set(d) == set(TWIST_CHANNELS) and all(v.shape == (n,) for v in d.values())
    assert set(run.gaps_m) == {"parking_pawl", "final_drive"}
    start = run.setup["sim_start_t_s"]
    t = run.t_s
    for v in (*run.simulated_rad.values(), *run.gaps_m.values()):
        assert np.all(np.isnan(v[t < start - 1e-9])) and np.all(np.isfinite(v[t >= start]))
    if name != "rocking":
        assert start == 0.0
    json.dumps(run.summary(), allow_nan=False)
    kinds = {e.kind for e in run.events}
    assert {"trigger", "release", "release_raw"} <= kinds


@pytest.mark.parametrize("name", NAMES)
def test_measured_twist_is_the_calibration_applied(runs: Runs, name: str) -> None:
    run = runs[name]
    for ch in TWIST_CHANNELS:
        c = run.calibration["channels"][ch]
        expect = (run.measured_mv[ch] - c["offset_mv"]) / c["gain_mv_per_rad"]
        assert np.allclose(run.measured_rad[ch], expect, rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", NAMES)
def test_nrmse_matches_a_numpy_recomputation(runs: Runs, name: str) -> None:
    run = runs[name]
    t = run.t_s
    for ch in TWIST_CHANNELS:
        for w in (1.0, 1.4):
            sel = (t >= 0) & (t <= w)
            m, s = run.measured_rad[ch][sel], run.simulated_rad[ch][sel]
            expect = np.sqrt(np.mean((m - s) ** 2)) / (m.max() - m.min())
            assert run.comparison is not None
            got = run.comparison.channels[ch].nrmse[f"{w:.1f}"]
            assert got == pytest.approx(expect, rel=1e-12)


def test_simulation_starts_from_the_loaded_static_twist(runs: Runs,
                                                        rig: System) -> None:
    for name in ("mass-release-1", "mass-release-2"):
        run = runs[name]
        setup = build_experiment(name, rig)
        theta = np.asarray(np.linalg.solve(
            rig.contact_stiffness((1, 1)),
            setup.torque_before_nm + rig.contact_offset_torque((1, 1))), dtype=np.float64)
        k = int(np.flatnonzero(run.t_s >= 0)[0])
        for ch in TWIST_CHANNELS:
            static = float(rig.channel("twist_" + ch).evaluate(theta))
            # the first sample is at most 0.5 ms after the release: barely moved
            assert run.simulated_rad[ch][k] == pytest.approx(static, rel=2e-3)


def test_accelerations_at_the_release_follow_the_removed_load(rig: System) -> None:
    setup = build_experiment("mass-release-2", rig)
    res = solve(rig, setup, t_eval_s=np.array([0.0, 1e-3]), duration_s=1e-3)
    alpha = angular_acceleration(rig, setup, res, np.array([0]))[:, 0]
    expect = np.linalg.solve(rig.inertia_kgm2, setup.torque_after_nm - setup.torque_before_nm)
    assert np.allclose(alpha, expect, rtol=1e-9, atol=1e-6 * np.abs(expect).max())


def test_simulated_impacts_sit_on_the_lash_flanks(runs: Runs) -> None:
    for name in ("mass-release-2", "rocking"):
        run = runs[name]
        assert run.impacts
        ts = twin_setup(load_measured(RECORDINGS / f"{name}.mcap"))
        assert ts.shift_s == pytest.approx(-run.setup["sim_start_t_s"])
        # impact times back to model time, simulated there: each gap is on its flank. Only the
        # first impacts: a re-run with other output times drifts apart after hundreds of them
        first = run.impacts[:6]
        t_model = np.array([(i.t_ns - run.release_t_ns) * 1e-9 + ts.shift_s for i in first])
        res = solve(ts.system, ts.setup, t_eval_s=t_model, duration_s=ts.setup.duration_s)
        for k, imp in enumerate(first):
            half = 0.5 * run.lash_m[imp.element]
            gap = res.gap(imp.element)[k]
            # 10 ns of closing: the ns rounding of the record and the root tolerance
            assert abs(gap - imp.side * half) <= abs(imp.rel_velocity_m_per_s) * 1e-8 + 1e-10


def test_accelerometers_are_simulated_where_the_model_has_the_coordinate(
        runs: Runs) -> None:
    run = runs["mass-release-2"]
    assert set(run.accel_simulated) == set(run.accel_measured)
    ta = run.accel_t_s
    bar = run.accel_simulated["bar_left_m_per_s2"]
    assert np.all(np.isnan(bar[ta < 0])) and np.all(np.isfinite(bar[ta >= 0]))
    # just after the release the bar end accelerates with the removed load over the hub
    # inertia (sign of the model's angle: the load pulled negative, so its removal is +)
    k = int(np.flatnonzero(ta >= 0)[0])
    assert bar[k] > 0
    assert run.calibration["accel"]["bar_left_m_per_s2"]["radius_m"] == pytest.approx(0.6)


# -- issue 4 acceptance -----------------------------------------------------------------------


def _lash(run: testrun.TestRun) -> LashComparison:
    assert run.comparison is not None and run.comparison.lash is not None
    lash: LashComparison = run.comparison.lash
    return lash


def test_experiment_one_has_no_lash_crossing(runs: Runs) -> None:
    lash = _lash(runs["mass-release-1"])
    for side in ("measured", "simulated"):
        assert getattr(lash, side).count == {"parking_pawl": 0, "final_drive": 0}
        assert getattr(lash, side).first_separation_t_s is None
    assert not runs["mass-release-1"].impacts


def test_experiment_two_crosses_the_pawl_and_final_drive_lash(runs: Runs) -> None:
    lash = _lash(runs["mass-release-2"])
    for side in ("measured", "simulated"):
        passages = getattr(lash, side)
        for element in ("parking_pawl", "final_drive"):
            kinds = [c.kind for c in passages.crossings if c.element == element]
            assert "separation" in kinds and "contact" in kinds
        assert not passages.double_sided  # single-sided impacts (paper fig. 21)
    assert lash.measured is not None and lash.simulated is not None
    t_meas = lash.measured.first_separation_t_s
    t_sim = lash.simulated.first_separation_t_s
    assert t_meas is not None and t_sim is not None
    assert abs(t_meas - t_sim) < 0.03
    assert {i.element for i in runs["mass-release-2"].impacts} == {"parking_pawl", "final_drive"}


def test_experiment_three_goes_from_double_to_single_sided(runs: Runs) -> None:
    run = runs["rocking"]
    for side in ("measured", "simulated"):
        lash = getattr(_lash(run), side)
        assert lash.double_sided
        assert lash.pattern == "double-single"
        kinds = [sw[2] for sw in lash.swings_s]
        assert kinds[0] == "double" and kinds[-1] == "single"
    rock = run.setup["rocking"]
    assert rock["hands_on_t_s"] < -1.0 and rock["rock_cycles"] >= 1


@pytest.mark.parametrize("name", NAMES)
def test_first_mode_within_five_percent_of_the_modal_value(runs: Runs, rig: System,
                                                           name: str) -> None:
    comparison = runs[name].comparison
    assert comparison is not None and comparison.first_mode is not None
    fm = comparison.first_mode
    f_model = _first_mode_hz(rig)
    assert fm.model_hz == pytest.approx(f_model, rel=1e-9)
    meas = fm.measured
    assert meas is not None
    assert len(meas.half_cycle_hz) >= 2
    if name == "rocking":
        # the emulator's rig rocks through the lash every cycle: no figure, and a reason why
        assert not meas.valid and meas.invalid_reasons
    else:
        assert meas.valid
        assert abs(meas.natural_hz / f_model - 1) < 0.05
    # recomputed from the reported extrema: half cycles and the natural frequency
    te = np.array(meas.extrema_t_s)
    assert np.allclose(meas.half_cycle_hz, 0.5 / np.diff(te), rtol=1e-12)
    free = ~np.array(meas.half_cycle_in_lash)
    assert meas.mean_hz == pytest.approx(np.mean(np.array(meas.half_cycle_hz)[free]))
    # the simulation's lash-free cycles ring at the model's damped first mode
    sim = fm.simulated
    assert sim is not None
    zeta = runs[name].setup["model_first_mode_damping_ratio"]
    assert sim.mean_hz == pytest.approx(f_model * math.sqrt(1 - zeta**2), rel=0.01)


def test_axle_modes_near_the_model(runs: Runs) -> None:
    for name in ("mass-release-1", "mass-release-2"):
        comparison = runs[name].comparison
        assert comparison is not None
        for ch, a in comparison.axle_mode.items():
            for side in ("measured", "simulated"):
                fit = getattr(a, side)
                assert abs(fit.hz / a.model_hz - 1) < 0.05, (name, ch, side)
                assert 0.02 < fit.damping_ratio < 0.1


def test_a_given_sensor_map_is_used() -> None:
    m = load_measured(RECORDINGS / "mass-release-1.mcap")
    run = run_against_twin(m, sensor_map=nominal_sensor_map())
    assert run.calibration["source"] == "datasheet"
    c = run.calibration["channels"]["axle_left"]
    assert c["gain_mv_per_rad"] == 1200.0 and c["offset_mv"] == 0.0
    assert np.allclose(run.measured_rad["axle_left"], run.measured_mv["axle_left"] / 1200.0)


def test_dropped_samples_leave_a_hole_and_change_nothing_else(runs: Runs) -> None:
    m = load_measured(RECORDINGS / "mass-release-1.mcap")
    blk = m.blocks["STRAIN"]
    t_s = m.t_s("STRAIN")
    keep = ~((t_s > 0.75) & (t_s < 0.7526))  # five frames lost
    assert (~keep).sum() == 5
    holed = dataclasses.replace(m, blocks={**m.blocks, "STRAIN": SignalBlock(
        "STRAIN", blk.t_ns[keep], {k: v[keep] for k, v in blk.values.items()})})
    run = run_against_twin(holed, sensor_map=SensorMap.from_dict(
        runs["mass-release-1"].calibration))
    full = runs["mass-release-1"]
    assert np.array_equal(run.t_ns, full.t_ns[keep])
    for ch in TWIST_CHANNELS:
        # no lash crossing: the exact solution at a time does not depend on the other times
        assert np.allclose(run.simulated_rad[ch], full.simulated_rad[ch][keep], rtol=0,
                           atol=1e-12, equal_nan=True)


def test_rocking_fit_refuses_a_record_that_starts_mid_rocking() -> None:
    """Without the rest before the hands go on, the cycles and the hands-on are unknowable."""
    from twin.analysis.replay import rocking_setup
    from twin.errors import ExperimentError
    from twin.powertrain.models import get_model

    t_s = np.arange(-2.0, 0.5, 5e-4)
    axle = np.where(t_s < 0, 0.01 * np.sin(2 * np.pi * 1.3 * t_s + 1.0), 0.0)
    with pytest.raises(ExperimentError, match=r"rec\.mcap: the record starts 0\.000 s before"):
        rocking_setup("rec.mcap", get_model("rig"), {}, t_s, axle, 0.0, 0.5)


def test_comparison_json_round_trips(runs: Runs) -> None:
    """The summary's comparison is the records' JSON form, strict JSON, and reads back."""
    for run in runs.values():
        assert run.comparison is not None
        d = run.comparison.to_dict()
        assert run.summary()["comparison"] == d
        text = json.dumps(d, allow_nan=False)  # NaN became null
        assert Comparison.from_dict(json.loads(text)).to_dict() == d


# -- issue 12 section 5: clipped samples, rocking recorded from the hands-off ----------------


@pytest.fixture(scope="module")
def from_hands_off() -> testrun.TestRun:
    """The shipped rocking test cut to start at the hands-off (the paper's way)."""
    return run_against_twin(load_measured(RECORDINGS / "rocking.mcap", pre_s=0.02))


def test_strain_limits_are_the_dbc_raw_range() -> None:
    # shipped DBC: 16-bit signed at 0.001 mV, so -32.768 .. 32.767 mV, half a step inside
    lim = strain_limits(shipped_rig())
    assert set(lim) == {"axle_left_mV", "axle_right_mV", "output_shaft_mV"}
    for lo, hi in lim.values():
        assert lo == pytest.approx(-32.768 + 0.0005) and hi == pytest.approx(32.767 - 0.0005)


def test_rocking_recorded_from_the_hands_off_replays(from_hands_off: testrun.TestRun) -> None:
    """No rocking and no rest before the hands-off in the record: the replay fits the state
    there to the free response instead of refusing the test."""
    cut = from_hands_off
    info = cut.setup["rocking"]
    assert info["start"] == "free response" and "before the hands let go" in info["why"]
    assert cut.setup["sim_start_t_s"] == 0.0
    t = (cut.t_ns - cut.release_t_ns) * 1e-9
    assert np.isfinite(cut.simulated_rad["axle_left"][t >= 0]).all()
    assert np.isnan(cut.simulated_rad["axle_left"][t < 0]).all()
    # the state fitted to the free response beats the rest over its window, and follows the
    # second after it: from a simulated rocking's state 0.13-0.14 over 1 s on this recording,
    # where the fit from the rest stays at 0.29 (the rig has two low modes, the shipped
    # values one: the identified twin gets 0.06-0.08)
    assert info["free_fit_from"].startswith("a rocking's state"), info["free_fit_from"]
    for ch in TWIST_CHANNELS:
        assert cut.comparison.channels[ch].nrmse["1.0"] < 0.2, ch
    system = get_model("rig")
    rest, _ = static_equilibrium(system, build_experiment("rocking", system).torque_after_nm)
    win = (t >= 0.0) & (t <= info["free_window_s"])
    for ch in TWIST_CHANNELS:
        meas = cut.measured_rad[ch][win]
        ok = np.isfinite(meas)
        p2p = float(np.ptp(meas[ok]))
        at_rest = float(np.sqrt(np.mean((system.channel("twist_" + ch).evaluate(rest)
                                         - meas[ok]) ** 2))) / p2p
        fitted = float(np.sqrt(np.mean((cut.simulated_rad[ch][win][ok] - meas[ok]) ** 2))) / p2p
        assert fitted == pytest.approx(info["free_window_nrmse"][ch], rel=1e-6), ch
        assert fitted < 0.9 * at_rest, (ch, fitted, at_rest)


def test_clipped_samples_are_left_out_of_the_nrmse(from_hands_off: testrun.TestRun) -> None:
    """Samples put at the raw range's ends after the free-fit window are counted and dropped:
    the NRMSE is the unclipped run's over the other samples (the calibration's end rest and
    the fit window are unchanged, so the simulation is the same)."""
    base = from_hands_off
    measured = load_measured(RECORDINGS / "rocking.mcap", pre_s=0.02)
    block = measured.blocks["STRAIN"]
    t_s = measured.t_s("STRAIN")
    hit = np.flatnonzero((t_s > 0.5) & (t_s < 0.95))[::7]
    values = dict(block.values)
    v = values["axle_left_mV"].copy()
    v[hit[::2]] = 32.767
    v[hit[1::2]] = -32.768
    values["axle_left_mV"] = v
    blocks = dict(measured.blocks, STRAIN=dataclasses.replace(block, values=values))
    clipped = run_against_twin(dataclasses.replace(measured, blocks=blocks))
    assert clipped.setup["clipped_samples"] == {"axle_left": hit.size, "axle_right": 0,
                                                "output_shaft": 0}
    assert base.setup["clipped_samples"] == dict.fromkeys(TWIST_CHANNELS, 0)
    np.testing.assert_array_equal(clipped.simulated_rad["axle_left"],
                                  base.simulated_rad["axle_left"])
    t = (base.t_ns - base.release_t_ns) * 1e-9
    meas = base.measured_rad["axle_left"].copy()
    meas[hit] = np.nan
    expect = nrmse_of(t, meas, base.simulated_rad["axle_left"], 1.0)
    got = clipped.comparison.channels["axle_left"].nrmse["1.0"]
    assert got == pytest.approx(expect, rel=1e-12)
    # unmasked, the 1 in 14 samples put ~27 mrad off (clipped mV over the 1200 mV/rad gain)
    # against a ~8 mrad RMS error raise the RMS by sqrt(1 + (27/8)**2 / 14) ~ 1.4
    win = (t >= 0) & (t <= 1.0)
    err = clipped.measured_rad["axle_left"][win] - base.simulated_rad["axle_left"][win]
    kept = np.isfinite(meas[win])
    assert np.sqrt(np.mean(err ** 2)) > 1.2 * np.sqrt(np.mean(err[kept] ** 2))
