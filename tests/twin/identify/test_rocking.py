"""Lashes from a rocking test: the shipped rocking recording (the emulator's own 11-DOF plant,
seed 1 like the other two, hands-on phase recorded) with its truth's gauge gains as a known
calibration. One twin set-up (a hand fit and a free-state fit, a few seconds); the lash fit
itself is in bench/identify.py (section E), too slow for the suite."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rigtwin.cli import main
from tests._identified import independent_rollers
from twin.analysis.measured import load_measured
from twin.analysis.rigfile import load_rig
from twin.identify.params import with_values, write_params
from twin.identify.rocking import (
    ANCHOR_ANGLE_RAD,
    flank_shift,
    rocking_anchor,
    rocking_twin,
)
from twin.identify.simulate import PRE_S, Simulations, fit_data
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml
from twin.powertrain.models import get_model

from .test_fit import known_gauges_rig

REPO = Path(__file__).resolve().parents[3]
ROCKING = REPO / "recordings" / "rocking.mcap"
WINDOW = (0.0, 1.0)


@pytest.fixture(scope="module")
def rocking(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path, dict[str, Any]]:
    d = tmp_path_factory.mktemp("rocking")
    truth = json.loads(ROCKING.with_suffix(".truth.json").read_text())
    rig = load_rig(known_gauges_rig(truth, d / "rig.toml"))
    return load_measured(ROCKING, rig=rig), independent_rollers(d / "split.toml"), \
        dict(rig.gauges)


def test_rocking_twin_bangs_on_both_flanks_as_the_plant_does(
        rocking: tuple[Any, Path, dict[str, Any]]) -> None:
    measured, params, gauges = rocking
    truth = json.loads(ROCKING.with_suffix(".truth.json").read_text())
    # the plant opens both lashes after the hands-off (its hidden truth)
    for name in ("parking_pawl", "final_drive"):
        assert any(b > 0.0 for _, b in truth["plant"]["open_intervals_s"][name])
    ts = rocking_twin(measured, params, gauges)
    assert ts.shift_s == 0.0 and ts.info["start"].startswith("free response")
    # the cost grid of a rocking test starts at the hands-off: no static level before it
    fd = fit_data(measured, WINDOW, 0.005, ts.sensor_map)
    assert fd.t_s[0] >= 0.0 > -PRE_S and fd.in_window.all()
    with Simulations(read_toml(params), [fd], WINDOW, gauges) as sims:
        # the twin started so reaches both flanks of both lashes (from the rest it never does)
        assert sims.far_flanks({}) == {"parking_pawl", "final_drive"}
        (twist, _), = sims.run({})
        assert all(np.isfinite(v).all() and v.shape == fd.t_s.shape for v in twist.values())


def test_anchored_runs_start_where_the_set_up_does_and_move_with_lash_and_state(
        rocking: tuple[Any, Path, dict[str, Any]]) -> None:
    measured, params, gauges = rocking
    ts = rocking_twin(measured, params, gauges)
    anchor = rocking_anchor(measured, ts)
    k = anchor.phi.shape[1]
    assert anchor.n_state == 2 * k and np.all(anchor.x_scale > 0)
    # a unit of state turns no part by more than the anchor's angle
    unit = np.abs(anchor.phi * anchor.x_scale[:k]).max(axis=0)
    assert np.all(unit <= ANCHOR_ANGLE_RAD * (1 + 1e-12))
    fd = fit_data(measured, WINDOW, 0.005, ts.sensor_map)
    doc = read_toml(params)
    with Simulations(doc, [fd], WINDOW, gauges) as plain, \
            Simulations(doc, [fd], WINDOW, gauges, anchors={0: anchor}) as anchored:
        (ref, _), = plain.run({})
        (same, _), = anchored.run({})
        for ch in ref:  # the same model from the same state: the same run
            np.testing.assert_allclose(same[ch], ref[ch], rtol=0, atol=1e-12)
        setups = anchored.setup_solves
        lash = doc["clearance"]["final_drive_lash_deg"]
        (wider, _), = anchored.run({"clearance.final_drive_lash_deg": 1.2 * lash})
        (moved, _), = anchored.run({"state.0.0": 1.0})
        assert anchored.setup_solves == setups  # no new set-up per value set
        for other in (wider, moved):
            assert max(float(np.abs(other[ch] - ref[ch]).max()) for ch in ref) > 1e-6


def test_cli_refuses_groups_a_rocking_test_does_not_inform(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    rc = main(["identify", str(ROCKING), "--params", str(DEFAULT_RIG_PARAMS), "--free",
               "friction,damping", "--out", str(tmp_path / "x.toml"), "-q"])
    err = capsys.readouterr().err
    assert rc == 1 and "nothing left to fit" in err
    assert "friction.torque_nm: refused: no recording of mass-release-1" in err
    assert not (tmp_path / "x.toml").exists()


def test_flank_shift_keeps_each_clearance_where_it_was_against_its_flanks(
        tmp_path: Path) -> None:
    """A new lash moves the centred flanks: the anchored state is moved with them, a closed
    clearance keeping its penetration (its contact force), an open one its fraction of the gap,
    every spring its twist (the parts move rigidly)."""
    doc = read_toml(DEFAULT_RIG_PARAMS)
    old = get_model("rig", DEFAULT_RIG_PARAMS)
    path = tmp_path / "lash.toml"
    write_params(path, with_values(doc, {
        "clearance.parking_pawl_lash_m": 1.2 * doc["clearance"]["parking_pawl_lash_m"],
        "clearance.final_drive_lash_deg": 0.9 * doc["clearance"]["final_drive_lash_deg"]}))
    new = get_model("rig", path)
    pawl, fd = old.clearances
    theta = np.random.default_rng(0).standard_normal(old.n_dof) * 2e-3
    g = pawl.gap_vector(old.n_dof)  # press the pawl 2 um past its loaded flank
    theta += g * (-(0.5 * pawl.lash_m + 2e-6) - float(pawl.displacement_m(theta))) / (g @ g)
    assert abs(float(fd.displacement_m(theta))) < 0.5 * fd.lash_m  # the mesh open
    moved = theta + flank_shift(new, theta, tuple(c.lash_m for c in old.clearances))
    x_pawl = float(new.clearances[0].displacement_m(moved))
    assert x_pawl == pytest.approx(-(0.5 * new.clearances[0].lash_m + 2e-6), rel=0, abs=1e-12)
    assert (float(new.clearances[1].displacement_m(moved)) / new.clearances[1].lash_m
            == pytest.approx(float(fd.displacement_m(theta)) / fd.lash_m, rel=1e-9))
    k = old.contact_stiffness((0, 0))  # the springs alone
    torque = k @ theta
    np.testing.assert_allclose(k @ moved, torque, rtol=0, atol=1e-8 * np.abs(torque).max())
    # the same lashes: nothing moves
    assert not flank_shift(old, theta, tuple(c.lash_m for c in old.clearances)).any()
