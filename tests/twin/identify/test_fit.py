"""Identification on an emulated experiment I with known truth (the emulator's own 11-DOF plant,
not the twin): a short window and two free values keep it cheap; the full targets are in
bench/identify.py. The friction truth is the plant's Coulomb torque at each roller; the twin's
flywheel friction acts on the hubs as ``F_fly * r_tyre / r_fly`` shared by the two sides."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daq.schema import DEFAULT_DBC
from rigtwin.cli import main
from rigtwin.commands import live
from tests._identified import independent_rollers
from twin.analysis.measured import load_measured
from twin.analysis.replay import run_against_twin, twin_setup
from twin.analysis.rigfile import SHIPPED_RIG_PATH, load_rig
from twin.analysis.testrun import TWIST_CHANNELS
from twin.identify.fit import (
    LASH_REFINE,
    IdentifyResult,
    _staged_fit,
    identified_header,
    identify,
)
from twin.identify.params import (
    FRICTION_KEY,
    GAIN_SCALE_WARNING,
    FreeParameter,
    IdentifyError,
    dump_params,
    expand,
    file_value,
    group_of,
    split_held,
    with_values,
    write_params,
)
from twin.identify.simulate import BAR_ACCELS, Simulations, fit_data
from twin.model.paramfile import DEFAULT_RIG_PARAMS, params_from_mapping, read_toml
from twin.powertrain.models import get_model

# what bench/identify.py case A frees; over 1.8 s: the first mode's two cycles and its stop
FREE = ["friction", "damping", "stiffness", "inertia"]
WINDOW = (0.0, 1.8)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    d = tmp_path_factory.mktemp("identify")
    rec, truth = d / "exp1.mcap", d / "exp1.truth.json"
    rc = main(["emulate", "-i", "virtual", "-c", f"idt{id(d)}", "--experiment",
               "mass-release-1", "--pre", "0.5", "--post", "1.8", "--record", str(rec),
               "--truth-json", str(truth), "-q"])
    assert rc == 0
    return rec, json.loads(truth.read_text())


def known_gauges_rig(truth: dict[str, Any], path: Path) -> Path:
    """The shipped rig file with the truth's gains as a shunt calibration (as a user gives)."""
    text = SHIPPED_RIG_PATH.read_text().replace('dbc = "shipped"',
                                                 f'dbc = "{DEFAULT_DBC}"')
    for g in truth["gauges"]:
        text += (f'\n[gauges.{g["channel"]}]\ngain_mv_per_rad = {g["gain_mv_per_rad"]!r}\n'
                 'source = "shunt"\n')
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def fitted(recorded: tuple[Path, dict[str, Any]]) -> IdentifyResult:
    rig = load_rig(known_gauges_rig(recorded[1], recorded[0].with_suffix(".rig.toml")))
    return identify([load_measured(recorded[0], rig=rig)], DEFAULT_RIG_PARAMS, FREE,
                    window_s=WINDOW, gauges=dict(rig.gauges))


@pytest.fixture(scope="module")
def fitted_split(recorded: tuple[Path, dict[str, Any]]) -> IdentifyResult:
    rig = load_rig(known_gauges_rig(recorded[1], recorded[0].with_suffix(".rig.toml")))
    start = independent_rollers(recorded[0].with_suffix(".split.toml"))
    return identify([load_measured(recorded[0], rig=rig)], start,
                    ["friction", "damping", "stiffness", "inertia.hub_kgm2"], window_s=WINDOW,
                    gauges=dict(rig.gauges))


def test_independent_rollers_recover_both_axles_alike(
        fitted_split: IdentifyResult, fitted: IdentifyResult,
        recorded: tuple[Path, dict[str, Any]]) -> None:
    """With one flywheel half per side the twin has the plant's two first modes: both axle
    stiffnesses come out within 3 % of the gauged axles (the rigid set is off on the right),
    the friction per side within 10 % (each half's torque acts on its own hub, no sharing)."""
    phys = recorded[1]["plant"]["physics"]
    geo = read_toml(DEFAULT_RIG_PARAMS)["geometry"]
    per_side = (fitted_split.value(FRICTION_KEY).value * geo["tyre_radius_m"]
                / geo["flywheel_radius_m"])
    assert per_side == pytest.approx(recorded[1]["plant"]["roller_friction_nm"], rel=0.10)
    ratio = {side: fitted_split.value(f"stiffness.axle_{side}_nm_per_rad").value
             / phys[f"axle_{side}_nm_per_rad"] for side in ("left", "right")}
    assert all(abs(r - 1) < 0.03 for r in ratio.values()), ratio
    assert abs(ratio["left"] - ratio["right"]) < 0.01, ratio  # no left/right compromise
    assert fitted_split.cost_after < fitted.cost_after  # the same data, a structure closer to it
    (fr_left, fr_right) = get_model("rig", write_params(
        recorded[0].with_suffix(".split-id.toml"), fitted_split.document)).frictions
    assert fr_left.torque_nm == fr_right.torque_nm == fitted_split.value(FRICTION_KEY).value


def test_friction_torque_within_ten_percent_of_the_plants(
        fitted: IdentifyResult, recorded: tuple[Path, dict[str, Any]]) -> None:
    geo = read_toml(DEFAULT_RIG_PARAMS)["geometry"]
    per_side = (fitted.value(FRICTION_KEY).value * geo["tyre_radius_m"]
                / geo["flywheel_radius_m"] / 2)
    assert per_side == pytest.approx(recorded[1]["plant"]["roller_friction_nm"], rel=0.10)


def test_fit_improves_every_channel_and_window(fitted: IdentifyResult) -> None:
    assert fitted.cost_after < fitted.cost_before
    for c in fitted.nrmse:
        if c.window_s[1] <= WINDOW[1]:
            assert c.after < c.before, c


def test_standard_errors_and_correlation_are_consistent(fitted: IdentifyResult) -> None:
    corr = fitted.correlation
    assert corr.shape == (len(fitted.values),) * 2
    np.testing.assert_allclose(np.diag(corr), 1.0, rtol=1e-9)
    np.testing.assert_allclose(corr, corr.T, atol=1e-10)
    for v in fitted.values:
        assert 0 < v.se < 0.5 * v.value and v.informed_by == fitted.recordings
    # every |corr| > 0.95 is named in the warnings, and only those
    names = [v.name for v in fitted.values]
    pairs = {(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))
             if abs(corr[i, j]) > 0.95}
    assert {(w.split(" and ")[0], w.split(" and ")[1].split(":")[0])
            for w in fitted.warnings if "correlation" in w} == pairs


def test_written_file_loads_and_replays_closer(
        fitted: IdentifyResult, recorded: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    out = write_params(tmp_path / "id.toml", fitted.document,
                       identified_header(fitted, str(DEFAULT_RIG_PARAMS)))
    system = get_model("rig", out)  # the validating loader replay/live --params use
    (fr,) = system.frictions
    assert fr.dofs == (system.dof("flywheel"), None)
    assert fr.torque_nm == pytest.approx(fitted.value(FRICTION_KEY).value)
    assert f"{FRICTION_KEY} = {fitted.value(FRICTION_KEY).value:.6g}" in out.read_text()
    m = load_measured(recorded[0])
    before = run_against_twin(m).comparison.channels
    after = run_against_twin(m, params_path=out).comparison.channels
    for ch in before:
        assert after[ch].nrmse["1.4"] < before[ch].nrmse["1.4"]


def test_lash_is_refused_without_experiment_two(recorded: tuple[Path, dict[str, Any]]) -> None:
    with pytest.raises(IdentifyError, match=r"clearance.parking_pawl_lash_m: refused.*"
                                            r"mass-release-2"):
        identify([load_measured(recorded[0])], DEFAULT_RIG_PARAMS, ["lash"], window_s=WINDOW)


def test_free_names_expand_and_unknown_ones_are_refused() -> None:
    assert expand(["friction", "friction.torque_nm", "lash"]) == [
        "friction.torque_nm", "clearance.parking_pawl_lash_m", "clearance.final_drive_lash_deg"]
    with pytest.raises(IdentifyError, match="'frction'"):
        expand(["frction"])


def test_lash_group_takes_the_files_extra_clearances() -> None:
    doc = read_toml(DEFAULT_RIG_PARAMS)
    doc["extra_clearance"] = [{"name": "spline_left", "shaft": "axle_left", "lash_deg": 0.4},
                              {"shaft": "axle_right", "lash_deg": 0.5}]
    names = expand(["lash"], doc)
    assert names[2:] == ["extra_clearance.spline_left.lash_deg",
                         "extra_clearance.axle_right_lash.lash_deg"]
    assert [group_of(n) for n in names] == ["lash"] * 4
    assert file_value(doc, names[3], "f.toml") == 0.5
    new = with_values(doc, {names[2]: 0.3})
    assert new["extra_clearance"][0]["lash_deg"] == 0.3
    assert doc["extra_clearance"][0]["lash_deg"] == 0.4  # the start document is not changed
    with pytest.raises(IdentifyError, match=r"no \[\[extra_clearance\]\] named 'spline_rihgt'"):
        file_value(doc, "extra_clearance.spline_rihgt.lash_deg", "f.toml")


def test_friction_values_keep_the_stiction_ratio_and_the_file_validates() -> None:
    doc = read_toml(DEFAULT_RIG_PARAMS)
    new = with_values(doc, {FRICTION_KEY: 2.0, "stiffness.axle_left_nm_per_rad": 12000.0})
    assert new["friction"] == [{"coordinate": "flywheel", "torque_nm": 2.0,
                                "stiction_torque_nm": pytest.approx(2.6)}]
    assert "friction" not in doc  # the start document is not changed
    again = with_values(new, {FRICTION_KEY: 1.0})
    assert again["friction"][0]["stiction_torque_nm"] == pytest.approx(1.3)
    params = params_from_mapping(tomllib.loads(dump_params(new)), "test")
    assert params.stiffness_axle_left_nm_per_rad == 12000.0
    assert params.options.frictions[0].torque_nm == 2.0
    assert math.isclose(params.options.frictions[0].stiction_torque_nm, 2.6)


def test_cli_writes_json_and_refuses_to_overwrite(
        recorded: tuple[Path, dict[str, Any]], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.toml"
    argv = ["identify", str(recorded[0]), "--free", "friction", "--window", "0:1",
            "--set", "inertia.hub_kgm2=0.45", "--out", str(out), "--json", "-q"]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert [v["name"] for v in res["values"]] == [FRICTION_KEY] and res["n_solves"] > 2
    assert res["held"] == {"inertia.hub_kgm2": 0.45}
    assert tomllib.loads(out.read_text())["inertia"]["hub_kgm2"] == 0.45
    get_model("rig", out)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "already exists" in err and str(out) in err
    assert main(["identify", str(recorded[0]), "--free", "nope", "--out",
                 str(tmp_path / "x.toml")]) == 1
    assert "'nope'" in capsys.readouterr().err
    assert main(["identify", str(recorded[0]), "--window", "4:1", "--out",
                 str(tmp_path / "y.toml")]) == 2
    assert "--window" in capsys.readouterr().err
    assert main(["identify", str(recorded[0]), "--accel-weight", "-1", "--out",
                 str(tmp_path / "z.toml")]) == 2
    assert "--accel-weight" in capsys.readouterr().err
    assert main(["identify", str(recorded[0]), "--set", "hub", "--out",
                 str(tmp_path / "s.toml")]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert main(["identify", str(recorded[0]), "--set", "inertia.nope_kgm2=1", "--out",
                 str(tmp_path / "s.toml")]) == 1
    err = capsys.readouterr().err
    assert "--set inertia.nope_kgm2" in err and err.count("\n") == 1


@pytest.fixture(scope="module")
def recorded_exp2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = tmp_path_factory.mktemp("identify2") / "exp2.mcap"
    assert main(["emulate", "-i", "virtual", "-c", f"idt2{id(rec)}", "--experiment",
                 "mass-release-2", "--pre", "0.5", "--post", "1.6", "--record", str(rec),
                 "-q"]) == 0
    return rec


def test_lash_is_refused_where_the_twin_never_reaches_the_far_flank(recorded_exp2: Path) -> None:
    """Experiment II (20 kg): the twin with the shipped values leaves the flanks and comes back
    to the same ones, so the lash sizes cannot change the twist: refused, named."""
    with pytest.raises(IdentifyError, match=r"parking_pawl_lash_m: refused.*far flank of "
                                            r"parking_pawl.*final_drive_lash_deg: refused"):
        identify([load_measured(recorded_exp2)], DEFAULT_RIG_PARAMS, ["lash"],
                 window_s=(0.0, 1.0))


def test_staged_fit_decides_on_the_lashes_with_the_fitted_values(recorded_exp2: Path) -> None:
    """With friction free too, the lashes are judged after the friction fit (stage 1): the
    plant's 20 kg release is single-sided (it never reaches a far flank, so its own lash sizes
    do not change its twist), the fitted twin neither: both refused, the friction fitted."""
    res = identify([load_measured(recorded_exp2)], DEFAULT_RIG_PARAMS, ["lash", "friction"],
                   window_s=(0.0, 1.0))
    assert [v.name for v in res.values] == [FRICTION_KEY]
    assert set(res.refused) == {"clearance.parking_pawl_lash_m", "clearance.final_drive_lash_deg"}
    assert sum("with the values fitted without the lashes" in w for w in res.warnings) == 2
    assert res.cost_after < res.cost_before


def test_live_twin_takes_the_identified_file(fitted: IdentifyResult, tmp_path: Path) -> None:
    out = write_params(tmp_path / "live.toml", fitted.document)
    opts = {"config": {"experiment": "mass-release-1"}, "sensor_map": None, "params": out,
            "backend": "auto", "rrd": None, "web": False, "quiet": True, "keep": False,
            "send_s": 0.1, "slack_s": 0.005}
    twin, _, _, _ = live._setup(opts)
    (fr,) = twin.system.frictions
    assert fr.torque_nm == pytest.approx(fitted.value(FRICTION_KEY).value)
    assert twin.system.params_path == str(out)


def test_bar_accelerations_on_the_grid_follow_the_plants(
        fitted_split: IdentifyResult, recorded: tuple[Path, dict[str, Any]]) -> None:
    """The accelerometer term: recorded bar accelerations (the plant's hub acceleration at the
    arm plus its mounting resonance and noise) low-passed onto the cost grid against the twin's
    with the identified values. Over the axle-mode ringing (0.02-0.3 s, 5-13 m/s^2 peak to peak)
    they agree to a few per cent; a wrong sign, arm or filter phase would be off by order 1."""
    rig = load_rig(recorded[0].with_suffix(".rig.toml"))
    m = load_measured(recorded[0], rig=rig)
    doc = fitted_split.document
    start = write_params(recorded[0].with_suffix(".acc.toml"), doc)
    ts = twin_setup(m, params_path=start, gauges=dict(rig.gauges))
    d = fit_data(m, WINDOW, 0.005, ts.sensor_map, with_accel=True)
    assert set(d.accel) == set(BAR_ACCELS)
    with Simulations(doc, [d], WINDOW, dict(rig.gauges)) as sims:
        ((sim, _),) = sims.run({})
    w = d.accel_ok & (d.t_s <= 0.3)
    for sig in BAR_ACCELS:
        meas, twin = d.accel[sig][w], sim[sig][w]
        assert np.ptp(meas) > 3.0
        assert np.sqrt(np.mean((meas - twin) ** 2)) / np.ptp(meas) < 0.1, sig


def test_free_gains_are_fixed_only_over_their_stiffness(
        recorded: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    """Gains free (load-step start, no rig file): the load step fixes gain / stiffness of each
    gauged section (the released torque is known), not the gain alone: each gain comes out
    scaled by k_twin / k_plant."""
    truth = recorded[1]
    phys = truth["plant"]["physics"]
    start = independent_rollers(tmp_path / "split.toml")
    res = identify([load_measured(recorded[0])], start,
                   ["friction", "damping", "stiffness", "gains"], window_s=WINDOW)
    k_twin = {ch: res.value(f"stiffness.{ch}_nm_per_rad").value for ch in TWIST_CHANNELS}
    for g in truth["gauges"]:
        ch = g["channel"]
        ratio = (res.value(f"gain.{ch}").value / g["gain_mv_per_rad"]
                 * phys[f"{ch}_nm_per_rad"] / k_twin[ch])
        # the step is ~1e3 times the bridge noise: 1 % leaves room for the structure's share
        # while a gain traded against stiffness (5-7 % here) fails
        assert ratio == pytest.approx(1.0, abs=0.01), ch
    assert GAIN_SCALE_WARNING in res.warnings  # the scale comes from the file's inertias
    # the output shaft's own mode is not excited: its gain and stiffness trade exactly, and the
    # warning says what separates them
    assert any("gain.output_shaft" in w and "--set stiffness.output_shaft_nm_per_rad" in w
               for w in res.warnings), res.warnings


def test_a_held_shaft_stiffness_gives_the_output_shafts_gain(
        recorded: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    """--set: the output shaft's stiffness known (its geometry, a torsion test) is held, and
    the load step then fixes the gain itself: gain / stiffness is what it fixes, to ~1 %."""
    truth = recorded[1]
    k_shaft = truth["plant"]["physics"]["output_shaft_nm_per_rad"]
    start = independent_rollers(tmp_path / "split.toml")
    key = "stiffness.output_shaft_nm_per_rad"
    res = identify([load_measured(recorded[0])], start,
                   ["friction", "damping", "stiffness.axle_left_nm_per_rad",
                    "stiffness.axle_right_nm_per_rad", "gains"], window_s=WINDOW,
                   held={key: k_shaft})
    gain = next(g["gain_mv_per_rad"] for g in truth["gauges"] if g["channel"] == "output_shaft")
    assert res.value("gain.output_shaft").value == pytest.approx(gain, rel=0.01)
    assert res.document["stiffness"]["output_shaft_nm_per_rad"] == k_shaft
    assert res.held == ((key, k_shaft),) and all(v.name != key for v in res.values)
    assert f"{key} = {k_shaft:.6g} (held" in identified_header(res, str(start))


def test_held_values_are_checked_before_the_fit() -> None:
    doc = read_toml(DEFAULT_RIG_PARAMS)
    out, gains = split_held(doc, {"inertia.hub_kgm2": 0.5, "gain.axle_left": -1200.0},
                            ["friction"], "rig.toml")
    assert out["inertia"]["hub_kgm2"] == 0.5 and gains == {"axle_left": -1200.0}
    assert doc["inertia"]["hub_kgm2"] != 0.5  # the caller's document untouched
    for held, free, what in (({"inertia.nope_kgm2": 1.0}, [], "inertia.nope_kgm2: not a key"),
                             ({"gain.pinion": 1.0}, [], "gain.pinion: no such gauge"),
                             ({"inertia.hub_kgm2": -1.0}, [], "must be finite and > 0"),
                             ({"gain.axle_left": 0.0}, [], "non-zero"),
                             ({"friction.torque_nm": 2.0}, ["friction"], "also free")):
        with pytest.raises(IdentifyError, match=what):
            split_held(doc, held, free, "rig.toml")


def test_lash_refinement_leaves_the_coarse_grid_on_a_rippled_cost() -> None:
    """The staged fit's lash stage on a cost with ripples (crossings appearing and going, as a
    rocking test's): least squares from the coarse grid's point stops at the ripple next to it
    (the coarse grid alone ends 7.6 % off here), the finer grids get within 2 %."""
    true_m = 0.0038 * 0.93
    lash = FreeParameter("clearance.parking_pawl_lash_m", "lash", 0.0038, 0.0038 * 0.2,
                         0.0038 * 5)

    class Reaches:  # the twin reaches the pawl's far flank: the lash is kept
        def far_flanks(self, values: dict[str, float]) -> set[str]:
            return {"parking_pawl"}

    def fun(u: np.ndarray) -> np.ndarray:
        x = float(u[0]) - math.log(true_m)
        return np.array([10 * x + 0.06 * math.sin(400 * x), 0.3 * x])

    u, kept, warnings = _staged_fit(fun, Reaches(), [lash],  # type: ignore[arg-type]
                                    np.array([math.log(0.0038)]), np.log([lash.lower]),
                                    np.log([lash.upper]), 30)
    assert LASH_REFINE and kept == {lash.name} and not warnings
    assert math.exp(u[0]) == pytest.approx(true_m, rel=0.02)
