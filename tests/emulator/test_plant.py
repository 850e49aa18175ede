"""The emulator's own plant: closed forms of the integrator, the rig's statics and modes, the
paper's observations (friction stops 5 kg within 3 cycles, 20 kg re-enters the lash), seeded
rigs, and independence from the twin's code."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from daq.errors import ConfigError
from emulator.physics.driveline import Driveline, DryFriction, Spring, Terms
from emulator.physics.rig import DEG, SPREAD, RigPhysics, build_driveline, varied
from emulator.physics.stepper import Phase, Stepper
from emulator.plant import EmulatedTest, Plant, PlantOutput, PlantParams, get_experiment
from emulator.truth import plant_truth

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def plant() -> Plant:
    return Plant.hidden(0)


@pytest.fixture(scope="module")
def release1(plant: Plant) -> PlantOutput:
    return plant.simulate(get_experiment("mass-release-1"), np.arange(-0.1, 3.0, 1e-3))


@pytest.fixture(scope="module")
def release2(plant: Plant) -> PlantOutput:
    return plant.simulate(get_experiment("mass-release-2"), np.arange(-0.1, 2.5, 5e-4))


# -- the integrator against closed forms (1-DOF networks) ---------------------------------------
def _one_dof(k: float, j: float, friction: float = 0.0, stiction: float = 0.0) -> Driveline:
    fr = (DryFriction("f", 0, friction, stiction),) if stiction else ()
    return Driveline(("x",), (j,), springs=(Spring("k", Terms(((0, 1.0),)), k),), friction=fr)


def _run(dl: Driveline, x0: float, t_end: float, regime: tuple[int, ...]) -> tuple:
    z0 = np.array([x0, 0.0, 0.0, 1.0, 1.0])
    st = Stepper(dl)
    traj = st.run([Phase(0.0, t_end, 0.0)], z0, regime)
    return st, traj


def test_one_dof_oscillates_at_its_closed_form_frequency() -> None:
    k, j, x0 = 4.0e4, 0.5, 1e-3
    st, traj = _run(_one_dof(k, j), x0, 0.2, ())
    t = np.linspace(0.0, 0.2, 777)  # off the step grid: exercises the dense output
    z, acc = st.sample(traj, t)
    w = math.sqrt(k / j)
    np.testing.assert_allclose(z[0], x0 * np.cos(w * t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(acc[0], -w * w * x0 * np.cos(w * t), rtol=0, atol=1e-12 * w * w)


def test_coulomb_friction_decays_4F_over_k_per_cycle_and_stops_in_the_band() -> None:
    """Kinetic = static friction F on a 1-DOF oscillator: each half cycle lasts pi/w and the
    turning points fall by 2F/k; it stops at the first turning point inside |x| <= F/k."""
    k, j, f, x0 = 1.0e4, 2.0, 3.0, 2.35e-3
    band = f / k
    st, traj = _run(_one_dof(k, j, f, f), x0, 1.0, (0,))
    w = math.sqrt(k / j)
    n_half = math.ceil((x0 - band) / (2 * band))  # half cycles until inside the band
    turns = np.arange(1, n_half + 1) * math.pi / w
    z, _ = st.sample(traj, turns)
    expected = (-1.0) ** np.arange(1, n_half + 1) * (x0 - 2 * band * np.arange(1, n_half + 1))
    np.testing.assert_allclose(z[0], expected, rtol=0, atol=1e-9 * x0)
    assert abs(expected[-1]) <= band < abs(expected[-2])
    stops = [e for e in traj.events if e.after == 0]
    assert stops[-1].t_s == pytest.approx(turns[-1], abs=2 * st.q_s)
    late, _ = st.sample(traj, np.array([turns[-1] + 0.01, 0.99]))
    np.testing.assert_allclose(late[0], expected[-1], rtol=0, atol=1e-12)  # stuck for good
    assert late[1].tolist() == [0.0, 0.0]


def test_stiction_holds_what_kinetic_friction_would_not() -> None:
    """Released at rest with k x0 between the kinetic and the static limit: it never moves."""
    k, j = 1.0e4, 2.0
    st, traj = _run(_one_dof(k, j, 1.0, 3.0), 2.5e-4, 0.2, (0,))  # k x0 = 2.5 N m
    z, _ = st.sample(traj, np.linspace(0, 0.2, 50))
    assert np.ptp(z[0]) == 0.0 and traj.events == []


# -- the rig ---------------------------------------------------------------------------------
def test_static_twists_are_load_over_stiffness(plant: Plant, release1: PlantOutput) -> None:
    """Before the drop each axle carries its hub torque, the ring both, the pinion (and the
    output shaft, propshaft and pawl) that over the final drive ratio; the tyres carry nothing."""
    p = plant.physics
    t_h = p.mean_load_torque_nm + 5.0 * 9.81 * p.arm_length_m
    before = release1.t_s < 0
    np.testing.assert_allclose(release1.twist_axle_left_rad[before],
                               t_h / p.axle_left_nm_per_rad, rtol=1e-9)
    np.testing.assert_allclose(release1.twist_axle_right_rad[before],
                               t_h / p.axle_right_nm_per_rad, rtol=1e-9)
    pinion_torque = 2 * t_h / p.final_drive_ratio
    np.testing.assert_allclose(release1.twist_output_shaft_rad[before],
                               pinion_torque / p.output_shaft_nm_per_rad, rtol=1e-9)
    gaps = dict(zip(plant.clearance_names, release1.gaps_m[:, 0], strict=True))
    pawl = p.pawl_lash_m / 2 + pinion_torque / p.pawl_radius_m / p.pawl_n_per_m
    assert gaps["parking_pawl"] == pytest.approx(pawl, rel=1e-9)
    mesh = (p.ring_radius_m * p.mesh_lash_deg * DEG / 2
            + 2 * t_h / p.ring_radius_m / p.mesh_n_per_m)  # fmt: skip
    assert gaps["final_drive"] == pytest.approx(mesh, rel=1e-9)
    spline = (p.spline_lash_deg * DEG / 2 + t_h / p.spline_nm_per_rad) * 0.015  # at r 15 mm
    assert gaps["spline_left"] == pytest.approx(spline, rel=1e-9)
    d = plant.driveline
    theta = release1.theta_rad[:, 0]
    assert theta[d.dof("roller_left")] == pytest.approx(theta[d.dof("hub_left")], rel=1e-12)


def test_nothing_released_stays_put(plant: Plant) -> None:
    out = plant.simulate(EmulatedTest("nothing", 0.0, 0.0), np.linspace(0.0, 0.5, 201))
    assert np.ptp(out.theta_rad, axis=1).max() < 1e-12
    assert np.abs(out.bar_left_accel_m_per_s2).max() < 1e-6


def test_nominal_rig_has_the_papers_modes(plant: Plant) -> None:
    f = plant.modes_hz
    assert f[0] == pytest.approx(1.44, abs=0.005)  # shuffle (paper 6.1)
    assert f[2] == pytest.approx(17.1, abs=0.05) and f[3] == pytest.approx(17.6, abs=0.1)
    bare = build_driveline(plant.physics, with_bar=False)  # paper: about 32-33 Hz
    assert 25.0 < bare.natural_frequencies_hz()[2] < 40.0


def test_friction_stops_5kg_within_the_third_cycle(plant: Plant, release1: PlantOutput) -> None:
    truth = plant_truth(plant, get_experiment("mass-release-1"), 3.0)
    period = 1.0 / plant.first_mode_hz()
    assert truth.impacts == 0  # no clunk at 5 kg
    assert truth.motion_stop_t_s is not None
    assert 2 * period < truth.motion_stop_t_s <= 3 * period
    late = release1.t_s > truth.motion_stop_t_s + 0.5  # the axle modes have rung out
    assert np.ptp(release1.twist_axle_left_rad[late]) < 1e-6
    early = (release1.t_s > 0) & (release1.t_s < period)
    assert np.ptp(release1.twist_axle_left_rad[early]) > 1e-3


def test_20kg_clunks_and_reenters_the_lash_on_the_second_cycle(plant: Plant,
                                                               release2: PlantOutput) -> None:
    period = 1.0 / plant.first_mode_hz()
    imps = release2.impacts
    assert {i.element for i in imps} >= {"parking_pawl", "final_drive", "spline_left"}
    assert all(i.t_s > 0 and i.side == 1 for i in imps)  # single-sided
    second = [i for i in imps if period < i.t_s < 2 * period]
    assert {i.element for i in second} >= {"parking_pawl", "final_drive"}
    # every impact sits on the lash boundary it was found at (to one time quantum)
    at = plant.simulate(get_experiment("mass-release-2"), [i.t_s for i in imps[:20]])
    for k, imp in enumerate(imps[:20]):
        c = plant.driveline.clearances[plant.clearance_names.index(imp.element)]
        x = at.gaps_m[plant.clearance_names.index(imp.element), k]
        q = plant.params.step_s / 2**plant.params.depth
        assert x == pytest.approx(c.half * c.terms.to_m, abs=2 * q * imp.rel_velocity_m_per_s)
        assert imp.rel_velocity_m_per_s > 0
    # the truth's open stretches: flanks apart inside, in contact just outside
    truth = plant_truth(plant, get_experiment("mass-release-2"), 2.5)
    pawl = plant.driveline.clearances[plant.clearance_names.index("parking_pawl")]
    spans = [(a, b) for a, b in truth.open_intervals_s["parking_pawl"] if b is not None]
    assert any(period < a < 2 * period for a, _ in spans)
    mids = [0.5 * (a + b) for a, b in spans]
    gap = plant.simulate(get_experiment("mass-release-2"), mids).gaps_m[
        plant.clearance_names.index("parking_pawl")]
    assert np.all(np.abs(gap) < pawl.half * pawl.terms.to_m)
    # the tyres stiffen at this load
    _, traj = plant.trajectory(get_experiment("mass-release-2"), 2.5)
    assert any(e.element.startswith("tyre_") for e in traj.events)


def test_prop_joint_lash_adds_a_clearance() -> None:
    p = Plant.hidden(0, PlantParams(prop_joint_lash_deg=1.5))
    assert "prop_joint" in p.clearance_names
    assert "prop_joint" not in Plant.hidden(0).clearance_names
    c = p.driveline.element("prop_joint")
    assert c.lash == pytest.approx(1.5 * DEG)  # type: ignore[union-attr]


def test_seeded_rigs() -> None:
    assert varied(0) == RigPhysics()
    a, b, c = varied(1), varied(1), varied(2)
    assert a == b and a != c
    base = RigPhysics()
    for f in dataclasses.fields(base):
        sigma = next((s for key, s in SPREAD.items() if key in f.name), 0.0)
        ratio = getattr(a, f.name) / getattr(base, f.name) if getattr(base, f.name) else 1.0
        assert abs(ratio - 1.0) <= 2.5 * sigma + 1e-12, f.name
    assert a.roller_kgm2 == base.roller_kgm2  # the vehicle mass is the rig's setting
    assert Plant(a).first_mode_hz() == pytest.approx(1.44, rel=0.15)
    assert Plant(a).first_mode_hz() != pytest.approx(1.44, rel=1e-4)


def test_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="unknown experiment"):
        get_experiment("mass-release-9")
    with pytest.raises(ConfigError):
        EmulatedTest("x", -1.0, 0.0)
    with pytest.raises(ConfigError, match="roller_stiction_nm"):
        RigPhysics(roller_friction_nm=2.0, roller_stiction_nm=1.0)
    with pytest.raises(ConfigError, match="friction_scale"):
        PlantParams(friction_scale=-1.0)
    with pytest.raises(ConfigError, match="kinetic"):
        _one_dof(1.0, 1.0, 2.0, 1.0)


def test_the_plant_imports_nothing_of_the_twins_model() -> None:
    """Importing the whole emulator loads no twin module but the test plan (and its error
    root); the static import graph says the same (tools/check_imports.py machinery)."""
    code = ("import sys, emulator.rig, emulator.plant, emulator.truth, emulator.physics.rig;"
            "print(sorted(m for m in sys.modules if m == 'twin' or m.startswith('twin.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert eval(out) == ["twin", "twin.errors", "twin.experiments",
                         "twin.experiments.definitions"]
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import check_imports  # type: ignore[import-not-found]  # lazy: a tool, not a package
    finally:
        sys.path.pop(0)
    modules = check_imports.project_modules(ROOT)
    targets = {i.target for name, path in modules.items() if name.startswith("emulator")
               for i in check_imports.scan(path, ROOT, set(modules))}
    twin_targets = {t for t in targets if t.split(".")[0] == "twin"}
    assert twin_targets == {"twin.experiments.definitions"}, twin_targets


def test_rig_release_matches_a_tight_radau_reference() -> None:
    """5 kg without friction: every lash stays closed and the tyres below their knee, so the rig
    is linear; over the first 60 ms (the axle modes and the start of the shuffle) the exact
    stepper must agree with scipy's Radau at rtol 1e-9 (the kHz contact modes make Radau slow)."""
    from scipy.integrate import solve_ivp  # lazy: only this test needs scipy.integrate

    plant = Plant.hidden(0, PlantParams(friction_scale=0.0))
    test = get_experiment("mass-release-1")
    t = np.linspace(0.0, 0.06, 121)
    out = plant.simulate(test, t)
    dl = plant.driveline
    n = dl.n_dof
    regime = dl.contact_regime()
    k, b = dl.stiffness_and_offset(regime)
    c = dl.damping_matrix(regime)
    load = np.zeros(n)
    load[list(dl.load_dofs)] = plant.mean_load_torque_nm
    minv = 1.0 / np.asarray(dl.inertia_kgm2)

    def rhs(_: float, y: np.ndarray) -> np.ndarray:
        return np.concatenate((y[n:], minv * (b + load - k @ y[:n] - c @ y[n:])))

    jac = np.block([[np.zeros((n, n)), np.eye(n)], [-minv[:, None] * k, -minv[:, None] * c]])
    y0 = np.concatenate((dl.equilibrium(plant.static_load_nm(test)), np.zeros(n)))
    ref = solve_ivp(rhs, (0.0, 0.06), y0, method="Radau", t_eval=t, rtol=1e-9,
                    atol=1e-12, jac=jac)
    assert ref.success
    g = dl.g(dl.element("axle_left").terms)
    scale = np.ptp(out.twist_axle_left_rad)
    np.testing.assert_allclose(out.twist_axle_left_rad, g @ ref.y[:n], rtol=0, atol=1e-6 * scale)
    assert all(np.all(np.abs(x) > cl.half * cl.terms.to_m)
               for x, cl in zip(out.gaps_m, dl.clearances, strict=True))  # stayed linear
