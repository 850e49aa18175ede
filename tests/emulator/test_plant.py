"""The emulator's plant: statics, the first mode, clunk only for the heavy masses, rocking."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import curve_fit

from daq.errors import ConfigError
from emulator.plant import (
    EmulatedTest,
    Plant,
    PlantOutput,
    PlantParams,
    get_experiment,
    hidden_rig_system,
)
from twin.powertrain.models import get_model

SEED = 11


@pytest.fixture(scope="module")
def plant() -> Plant:
    return Plant.hidden(SEED)


@pytest.fixture(scope="module")
def frictionless() -> Plant:
    return Plant.hidden(SEED, PlantParams(tyre_friction_nm=0.0))


@pytest.fixture(scope="module")
def release1(plant: Plant) -> PlantOutput:
    return plant.simulate(get_experiment("mass-release-1"), np.arange(-0.2, 3.0, 1e-3))


@pytest.fixture(scope="module")
def release1_linear(frictionless: Plant) -> PlantOutput:
    return frictionless.simulate(get_experiment("mass-release-1"), np.arange(-0.2, 3.0, 1e-3))


@pytest.fixture(scope="module")
def release2(plant: Plant) -> PlantOutput:
    return plant.simulate(get_experiment("mass-release-2"), np.arange(-0.2, 2.0, 5e-4))


def _shaft_stiffness(plant: Plant, channel: str) -> float:
    ch = plant.system.channel(channel)
    i, j = ch.dofs
    return float(-plant.system.stiffness_nm_per_rad[i, j])


def test_static_twist_is_load_over_stiffness(plant: Plant, release1: PlantOutput) -> None:
    """Before the release the axles carry the hub loads and the output shaft their sum / n_F.

    The two tyres drive one flywheel set, so unequal axles close a small torque loop through it:
    each axle alone carries its hub load only to a fraction of a per cent, their sum exactly."""
    test = get_experiment("mass-release-1")
    hub_torque = plant.mean_load_torque_nm + test.mass_left_kg * 9.81 * plant.arm_length_m
    before = release1.t_s < 0
    axle_torques = [
        _shaft_stiffness(plant, ch) * twist[before]
        for ch, twist in (("twist_axle_left", release1.twist_axle_left_rad),
                          ("twist_axle_right", release1.twist_axle_right_rad))
    ]  # fmt: skip
    for torque in axle_torques:
        np.testing.assert_allclose(torque, hub_torque, rtol=5e-3)
    np.testing.assert_allclose(axle_torques[0] + axle_torques[1], 2 * hub_torque, rtol=1e-9)
    fd = plant.system.clearance("final_drive")
    ratio = abs(fd.coefficients_m[1] / fd.coefficients_m[0])  # r_ring / r_pinion
    expected_os = 2 * hub_torque / ratio / _shaft_stiffness(plant, "twist_output_shaft")
    np.testing.assert_allclose(release1.twist_output_shaft_rad[before], expected_os, rtol=1e-9)


def test_equilibrium_is_held_by_the_integrator(plant: Plant) -> None:
    """Releasing nothing: the integrated driveline must stay exactly where the statics put it."""
    out = plant.simulate(EmulatedTest("nothing", 0.0, 0.0), np.linspace(0.0, 0.5, 501))
    assert np.ptp(out.theta_rad, axis=1).max() < 1e-9
    assert np.abs(out.bar_left_accel_m_per_s2).max() < 1e-4


def test_release_oscillates_at_the_first_mode(frictionless: Plant,
                                              release1_linear: PlantOutput) -> None:
    """Without friction (and no clunk at 5 kg) the response after the axle modes have died out is
    the damped first mode of the hidden System, found from its state-space eigenvalues."""
    s = frictionless.system
    n = s.n_dof
    k = s.contact_stiffness((1, 1))
    minv = np.linalg.inv(s.inertia_kgm2)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ k, -minv @ s.damping_nms_per_rad]])
    lam = np.linalg.eigvals(a)
    lam = lam[lam.imag > 1e-3]
    first = lam[np.argmin(np.abs(lam))]
    f_d, sigma = first.imag / (2 * np.pi), -first.real
    assert 1.2 < f_d < 1.7  # the rig's shuffle mode (paper: 1.44 Hz)

    t = release1_linear.t_s
    sel = t > 0.6
    tw = release1_linear.twist_axle_left_rad[sel]
    eq = frictionless.mean_load_torque_nm / _shaft_stiffness(frictionless, "twist_axle_left")

    def model(tt: np.ndarray, amp: float, dec: float, f: float, ph: float) -> np.ndarray:
        return eq + amp * np.exp(-dec * (tt - 0.6)) * np.cos(2 * np.pi * f * tt + ph)

    x = tw - eq
    crossings = t[sel][np.nonzero(np.diff(np.sign(x)))[0]]
    f0 = 0.5 / np.mean(np.diff(crossings))  # start the fit from the zero crossings, not f_d
    p, _ = curve_fit(model, t[sel], tw, p0=(np.abs(x).max(), 1.0, f0, 0.0), maxfev=20000)
    assert abs(p[2]) == pytest.approx(f_d, rel=0.02)
    assert p[1] == pytest.approx(sigma, rel=0.15)


def test_dry_friction_stops_the_motion_sooner(
    release1: PlantOutput, release1_linear: PlantOutput
) -> None:
    late = release1.t_s > 2.0
    with_friction = np.ptp(release1.twist_axle_left_rad[late])
    without = np.ptp(release1_linear.twist_axle_left_rad[late])
    assert with_friction < 0.7 * without


def test_no_clunk_at_5kg(plant: Plant, release1: PlantOutput) -> None:
    assert release1.impacts == ()
    for c, x in zip(plant.system.clearances, release1.gaps_m, strict=True):
        assert np.all(np.abs(x) > c.lash_m / 2), c.name  # flanks stay in contact


def test_clunk_at_20kg(plant: Plant, release2: PlantOutput) -> None:
    names = {i.element for i in release2.impacts}
    assert names == {"parking_pawl", "final_drive"}
    assert all(i.t_s > 0 for i in release2.impacts)
    assert {i.side for i in release2.impacts} == {1}  # single-sided: back on the loaded flank
    for c, x in zip(plant.system.clearances, release2.gaps_m, strict=True):
        assert np.any(np.abs(x) < c.lash_m / 2), c.name  # teeth separate
    # every impact sits exactly on the lash boundary it was detected at
    at = plant.simulate(get_experiment("mass-release-2"), [i.t_s for i in release2.impacts])
    for k, imp in enumerate(release2.impacts):
        c = plant.system.clearance(imp.element)
        x = at.gaps_m[plant.system.clearances.index(c), k]
        assert x == pytest.approx(imp.side * c.lash_m / 2, rel=1e-6)
        assert np.sign(imp.rel_velocity_m_per_s) == imp.side  # closing, not opening


def test_rocking_double_sided_then_single_sided(plant: Plant) -> None:
    test = get_experiment("rocking")
    out = plant.simulate(test, np.arange(-test.rocking_duration_s, 1.0, 1e-3))
    during = {(i.element, i.side) for i in out.impacts if i.t_s < 0}
    after = {(i.element, i.side) for i in out.impacts if i.t_s > 0.3}
    assert {("final_drive", 1), ("final_drive", -1)} <= during
    assert after and {side for _, side in after} == {1}


def test_accelerations_are_the_derivative_of_the_speeds(plant: Plant,
                                                        release2: PlantOutput) -> None:
    hub = plant.system.dof("hub_left")
    t = release2.t_s
    num = np.gradient(release2.omega_rad_per_s[hub], t) * plant.arm_length_m
    sel = (t > 0.01) & (t < 0.25)  # smooth stretch before the first impact
    np.testing.assert_allclose(release2.bar_left_accel_m_per_s2[sel], num[sel],
                               atol=0.02 * np.abs(num[sel]).max())
    assert release2.magnet_left[t < 0].all() and not release2.magnet_left[t >= 0].any()


def test_hidden_parameters_are_seeded_and_close_to_nominal() -> None:
    a, fa = hidden_rig_system(1)
    b, fb = hidden_rig_system(1)
    c, fc = hidden_rig_system(2)
    assert fa == fb and fa != fc
    np.testing.assert_array_equal(a.stiffness_nm_per_rad, b.stiffness_nm_per_rad)
    assert not np.allclose(a.stiffness_nm_per_rad, c.stiffness_nm_per_rad)
    assert all(0.7 < f < 1.3 for f in fa.values()) and any(abs(f - 1) > 0.01 for f in fa.values())
    nominal = Plant(get_model("rig", with_bar=True)).first_mode_hz()
    assert Plant(a).first_mode_hz() == pytest.approx(nominal, rel=0.1)
    assert Plant(a).first_mode_hz() != pytest.approx(nominal, rel=1e-6)


def test_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="unknown experiment"):
        get_experiment("mass-release-9")
    with pytest.raises(ConfigError):
        EmulatedTest("x", -1.0, 0.0)
    s = get_model("rig", with_bar=True)
    with pytest.raises(ConfigError, match="load_dofs"):
        Plant(dataclasses.replace(s, load=None)).simulate(get_experiment("mass-release-1"), [0.0])
