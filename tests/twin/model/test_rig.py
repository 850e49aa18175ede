"""The 10-DOF rig model: structure, sign convention, registry."""

from __future__ import annotations

import copy
import itertools
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from twin.errors import ModelError, ParameterError
from twin.experiments.registry import build_experiment
from twin.model.modal import modal_analysis
from twin.model.paramfile import (
    DEFAULT_RIG_PARAMS,
    ExtraClearanceSpec,
    FrictionSpec,
    RigOptions,
    RigParams,
    StiffeningSpec,
    check_natural_frequencies,
    params_from_mapping,
    read_toml,
)
from twin.model.rig import RIG_DOFS, build_rig, load_rig_params
from twin.model.system import System
from twin.powertrain.models import MODELS, get_model
from twin.solvers.integrate import solve


@pytest.fixture(scope="module")
def params() -> RigParams:
    return load_rig_params()


def test_structure(params: RigParams) -> None:
    s = build_rig(params)
    assert s.n_dof == 10 and s.dof_names == RIG_DOFS
    assert [c.name for c in s.clearances] == ["parking_pawl", "final_drive"]
    assert {c.name for c in s.channels} == {
        "twist_axle_left",
        "twist_axle_right",
        "twist_output_shaft",
    }
    assert s.load is not None and s.load.dofs == (s.dof("hub_left"), s.dof("hub_right"))
    assert s.params_path == str(DEFAULT_RIG_PARAMS)
    k = s.stiffness_nm_per_rad
    np.testing.assert_allclose(k, k.T, rtol=0, atol=0)
    assert np.linalg.eigvalsh(k).min() > -1e-9 * np.abs(k).max()
    assert np.count_nonzero(s.inertia_kgm2 - np.diag(np.diag(s.inertia_kgm2))) == 0


def test_clearances_carry_the_paper_values(params: RigParams) -> None:
    s = build_rig(params)
    pawl, fd = s.clearance("parking_pawl"), s.clearance("final_drive")
    assert pawl.dofs == (s.dof("trans_ring_gear"), None)
    assert abs(pawl.coefficients_m[0]) == pytest.approx(0.0605)
    assert (pawl.stiffness_n_per_m, pawl.lash_m) == (2e8, pytest.approx(3.8e-3))
    assert fd.dofs == (s.dof("fd_pinion"), s.dof("fd_ring"))
    assert fd.stiffness_n_per_m == 5e8
    r_ring = abs(fd.coefficients_m[1])
    assert fd.lash_m == pytest.approx(math.radians(1.1) * r_ring, rel=1e-12)
    assert r_ring / abs(fd.coefficients_m[0]) == pytest.approx(params.geometry_final_drive_ratio)


def test_mass_load_closes_side_plus_one_and_twists_read_positive(params: RigParams) -> None:
    s = build_rig(params)
    assert s.load is not None
    sign = s.load.torque_sign
    t = np.zeros(s.n_dof)
    t[list(s.load.dofs)] = sign * 100.0
    theta = np.asarray(np.linalg.solve(s.contact_stiffness((1, 1)), t), dtype=np.float64)
    for c in s.clearances:
        assert c.displacement_m(theta) > 0.0, c.name
    for ch in s.channels:
        assert ch.evaluate(theta) > 0.0, ch.name
    # the pawl holds both hub torques reduced by the final drive: F r = 2 * 100 N m / n_F
    pawl = s.clearance("parking_pawl")
    force = pawl.stiffness_n_per_m * pawl.displacement_m(theta)
    n_f = params.geometry_final_drive_ratio
    assert float(force) * 0.0605 == pytest.approx(200.0 / n_f, rel=1e-9)


def test_without_bar(params: RigParams) -> None:
    a, b = build_rig(params), build_rig(params, with_bar=False)
    h = a.dof("hub_left")
    assert a.inertia_kgm2[h, h] - b.inertia_kgm2[h, h] == pytest.approx(
        params.inertia_torsion_bar_kgm2
    )
    assert a.load is not None and b.load is not None
    assert b.load.mean_load_torque_nm == 0.0
    assert a.load.mean_load_torque_nm == pytest.approx(
        9.81
        * (
            params.load_electromagnet_mass_kg * params.load_arm_length_m
            + params.load_torsion_bar_mass_kg * params.load_torsion_bar_cg_arm_m
        )
    )


@pytest.mark.parametrize(
    ("state", "n_rigid"), [((1, 1), 0), ((-1, 1), 0), ((0, 1), 1), ((1, 0), 1), ((0, 0), 2)]
)
def test_rigid_body_modes_per_contact_state(
    params: RigParams, state: tuple[int, int], n_rigid: int
) -> None:
    r = modal_analysis(build_rig(params), state)
    assert sum(m.rigid for m in r.modes) == n_rigid
    assert all(m.frequency_hz == 0.0 for m in r.modes[:n_rigid])
    assert all(m.frequency_hz > 1.0 for m in r.modes[n_rigid:])


def test_rigid_mode_follows_the_gear_ratios(params: RigParams) -> None:
    s = build_rig(params)
    shape = np.array(modal_analysis(s, (0, 1)).modes[0].shape)
    n_f = params.geometry_final_drive_ratio
    n_eff = params.geometry_tyre_radius_m / params.geometry_flywheel_radius_m
    expected = np.array([1, 1, 1, 1, 1 / n_f, 1 / n_f, 1 / n_f, 1 / n_f, 1 / n_f, n_eff / n_f])
    np.testing.assert_allclose(shape, expected, rtol=1e-8)


def test_registry(params: RigParams, tmp_path: Path) -> None:
    assert "rig" in MODELS
    a = get_model("rig")
    b = build_rig(params)
    np.testing.assert_array_equal(a.stiffness_nm_per_rad, b.stiffness_nm_per_rad)
    np.testing.assert_array_equal(a.damping_nms_per_rad, b.damping_nms_per_rad)
    f = tmp_path / "stiff.toml"
    f.write_text(
        DEFAULT_RIG_PARAMS.read_text().replace(
            "axle_left_nm_per_rad = ", "axle_left_nm_per_rad = 2"
        )
    )
    c = get_model("rig", f, with_bar=False)
    assert c.params_path == str(f)
    assert c.stiffness_nm_per_rad[4, 5] < a.stiffness_nm_per_rad[4, 5]  # 2xxxxx N m/rad
    with pytest.raises(ModelError, match="unknown model 'nope'"):
        get_model("nope")
    with pytest.raises(ModelError, match="unknown option"):
        get_model("rig", colour="red")


def test_inertial_damping_is_on_the_tyre_diagonal(params: RigParams) -> None:
    a = build_rig(params)
    b = build_rig(replace(params, damping_tyre_inertial_each_nms_per_rad=0.0))
    diff = a.damping_nms_per_rad - b.damping_nms_per_rad
    expected = np.zeros((10, 10))
    for name in ("tyre_left", "tyre_right"):
        expected[a.dof(name), a.dof(name)] = params.damping_tyre_inertial_each_nms_per_rad
    np.testing.assert_allclose(diff, expected, atol=1e-12)


def _with_options(params: RigParams, **options: object) -> System:
    return build_rig(replace(params, options=RigOptions(**options)))  # type: ignore[arg-type]


def test_extra_clearance_turns_the_shaft_into_a_dead_zone_spring(params: RigParams) -> None:
    base = build_rig(params)
    s = _with_options(params, extra_clearances=(ExtraClearanceSpec("spline", "axle_left", 0.4),))
    assert [c.name for c in s.clearances] == ["parking_pawl", "final_drive", "spline"]
    spline = s.clearance("spline")
    assert spline.lash_m == pytest.approx(math.radians(0.4))
    # Open, the axle spring is gone; closed on either flank, K is the viscous model's again.
    ring, hub = s.dof("fd_ring"), s.dof("hub_left")
    k_axle = params.stiffness_axle_left_nm_per_rad
    assert base.stiffness_nm_per_rad[ring, hub] - s.stiffness_nm_per_rad[ring, hub] == -k_axle
    for side in (1, -1):
        np.testing.assert_allclose(s.contact_stiffness((1, 1, side)),
                                   base.contact_stiffness((1, 1)), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(s.damping_nms_per_rad, base.damping_nms_per_rad)


def test_extra_clearance_with_its_own_part_adds_a_coordinate_the_gauge_does_not_see(
        params: RigParams) -> None:
    k_c, j_c = 3.0e5, 0.004
    s = _with_options(params, extra_clearances=(
        ExtraClearanceSpec("spline_left", "axle_left", 0.4, k_c, j_c),))
    assert s.dof_names == (*RIG_DOFS, "spline_left")
    ring, part, hub = s.dof("fd_ring"), s.dof("spline_left"), s.dof("hub_left")
    assert s.inertia_kgm2[part, part] == j_c
    spline = s.clearance("spline_left")
    assert spline.lash_m == pytest.approx(math.radians(0.4))
    # the gauge measures the axle's elastic twist (part -> hub), not the spline gap
    ch = s.channel("twist_axle_left")
    assert dict(zip(ch.dofs, ch.coefficients, strict=True)) == {part: 1.0, hub: -1.0}
    # closed, the spline and the axle are in series: statically (the ring held, a hub torque)
    # the part carries no net torque, so k_c * spline gap = k_axle * gauge twist
    k = s.contact_stiffness((1, 1, 1))
    k_axle = params.stiffness_axle_left_nm_per_rad
    assert k[ring, part] == pytest.approx(-k_c) and k[part, hub] == pytest.approx(-k_axle)
    torque = np.zeros(s.n_dof)
    torque[hub] = -10.0
    free = [i for i in range(s.n_dof) if i != ring]
    theta = np.zeros(s.n_dof)
    theta[free] = np.linalg.solve(k[np.ix_(free, free)], torque[free])
    gauge = float(ch.evaluate(theta))
    assert gauge != 0.0
    assert k_c * (theta[ring] - theta[part]) == pytest.approx(k_axle * gauge, rel=1e-9)
    assert len(modal_analysis(s).modes) == len(modal_analysis(build_rig(params)).modes) + 1


def test_extra_clearance_part_names_a_new_coordinate(params: RigParams) -> None:
    with pytest.raises(ModelError, match="'hub_left' is already a coordinate"):
        _with_options(params, extra_clearances=(
            ExtraClearanceSpec("hub_left", "axle_left", 0.4, 3e5, 0.004),))


def test_stiffening_tyre_kinks_are_not_impacts(params: RigParams) -> None:
    bp, extra = 2e-4, 8000.0
    s = _with_options(params, tyre_stiffening=StiffeningSpec(bp, extra))
    kinks = [c for c in s.clearances if not c.counts_impacts]
    assert [c.name for c in kinks] == ["tyre_stiffening_left", "tyre_stiffening_right"]
    hub, tyre = s.dof("hub_left"), s.dof("tyre_left")
    k2 = s.contact_stiffness((1, 1, 1, 0)) - s.contact_stiffness((1, 1, 0, 0))
    assert [k2[hub, hub], k2[tyre, tyre], -k2[hub, tyre]] == pytest.approx([extra] * 3,
                                                                         rel=1e-12)
    assert kinks[0].lash_m == 2.0 * bp
    res = solve(s, build_experiment("mass-release-2", s, duration_s=0.5), dt_s=5e-4)
    kinked = {e.element for e in res.events if e.kind == "impact"}
    assert {"tyre_stiffening_left", "tyre_stiffening_right"} <= kinked
    assert res.impacts
    assert {i.element for i in res.impacts} <= {"parking_pawl", "final_drive"}


def test_friction_elements_from_the_options(params: RigParams) -> None:
    s = _with_options(params, frictions=(
        FrictionSpec("rollers", "tyre_left", None, 2.0, 2.5),
        FrictionSpec("bearing", "flywheel", "tyre_right", 1.0, 1.0),
        FrictionSpec("off", "tyre_right", None, 0.0, 0.0),
    ))
    assert [(f.name, f.dofs, f.torque_nm, f.stiction_torque_nm) for f in s.frictions] == [
        ("rollers", (s.dof("tyre_left"), None), 2.0, 2.5),
        ("bearing", (s.dof("flywheel"), s.dof("tyre_right")), 1.0, 1.0),
    ]
    np.testing.assert_array_equal(s.stiffness_nm_per_rad, build_rig(params).stiffness_nm_per_rad)


def test_per_side_hub_inertias_change_only_their_hub(params: RigParams, tmp_path: Path) -> None:
    base = build_rig(params).inertia_kgm2
    s = build_rig(replace(params, inertia_hub_right_kgm2=0.9))
    diff = np.flatnonzero(np.diag(s.inertia_kgm2) != np.diag(base))
    assert diff.tolist() == [s.dof("hub_right")]
    assert s.inertia_kgm2[diff[0], diff[0]] == 0.9 + params.inertia_torsion_bar_kgm2
    text = DEFAULT_RIG_PARAMS.read_text().replace(
        "[stiffness]", "hub_left_kgm2 = 0.5  # test: the left hub alone\n\n[stiffness]", 1)
    (f := tmp_path / "sides.toml").write_text(text)
    p = load_rig_params(f)
    assert (p.hub_kgm2("left"), p.hub_kgm2("right")) == (0.5, params.inertia_hub_kgm2)
    with pytest.raises(ParameterError, match=r"inertia.hub_left_kgm2 = -0.5.*positive"):
        (f2 := tmp_path / "neg.toml").write_text(text.replace("= 0.5", "= -0.5"))
        load_rig_params(f2)


def test_flywheel_shaft_splits_the_set_and_a_stiff_one_is_the_rigid_set(
        params: RigParams) -> None:
    rigid = build_rig(params)
    k_shaft = 1e12
    split = build_rig(replace(params, stiffness_flywheel_shaft_nm_per_rad=k_shaft))
    assert split.dof_names == (*RIG_DOFS, "flywheel_right")
    fl, fr, tr = split.dof("flywheel"), split.dof("flywheel_right"), split.dof("tyre_right")
    k = split.stiffness_nm_per_rad
    assert k[tr, fl] == 0.0 and k[tr, fr] != 0.0 and k[fl, fr] == -k_shaft
    m = np.diag(split.inertia_kgm2)
    assert m[fl] == m[fr] == 0.5 * params.inertia_flywheel_kgm2
    state = (1, 1)
    f_rigid = check_natural_frequencies(rigid, state, 0, "rigid")
    f_split = check_natural_frequencies(split, state, 0, "split")
    # a shaft 5e5 times stiffer than a roller contact: the rigid set's modes, plus the halves
    # against each other at sqrt(k (1/J1 + 1/J2)) = sqrt(4 k / J)
    np.testing.assert_allclose(f_split[:10], f_rigid, rtol=1e-3)
    j_fly = params.inertia_flywheel_kgm2
    assert f_split[10] == pytest.approx(math.sqrt(4 * k_shaft / j_fly) / (2 * math.pi), rel=1e-3)
    soft = build_rig(replace(params, stiffness_flywheel_shaft_nm_per_rad=1.0))
    f_soft = check_natural_frequencies(soft, state, 0, "soft")
    # independent rollers: each side has its own first mode (the axles differ), both near 1.4 Hz
    assert 1.0 < f_soft[0] < f_soft[1] < 2.0 < f_soft[2]


def test_one_scale_on_inertias_stiffnesses_and_damping_is_invisible_to_the_gauges() -> None:
    """Why gauge gains are only as good as the file's inertias (twin.identify): inertias,
    stiffnesses and damping times s, lashes and the tyre knee over s, friction and load as they
    are, give every coordinate 1/s of the motion. A gauge of gain s*G then reads what one of
    gain G reads on the unscaled rig: twist readings cannot fix the scale.

    In every contact state the scaled rig's equations are the unscaled ones times s for the
    motion over s (closed form, so lash crossings keep the symmetry), and a stick-slip release
    shows it in time. A clunk is not compared in time: its chattering re-contacts amplify
    round-off by about 1e6 within a second, so the two runs agree only to what the CPU gives."""
    doc = read_toml(DEFAULT_RIG_PARAMS)
    doc["friction"] = [{"coordinate": "flywheel", "torque_nm": 2.0, "stiction_torque_nm": 2.6}]
    doc["tyre_stiffening"] = {"breakpoint_rad": 0.004, "extra_stiffness_nm_per_rad": 8000.0}
    doc["damping"]["parking_pawl_contact_ns_per_m"] = 3000.0
    s_ = 1.37
    big_doc = copy.deepcopy(doc)
    for section in ("inertia", "stiffness", "damping"):
        big_doc[section] = {k: v * s_ for k, v in doc[section].items()}
    big_doc["clearance"] = {k: v / s_ for k, v in doc["clearance"].items()}
    big_doc["tyre_stiffening"] = {"breakpoint_rad": 0.004 / s_,
                                  "extra_stiffness_nm_per_rad": 8000.0 * s_}
    base, big = (build_rig(params_from_mapping(d, "scale test")) for d in (doc, big_doc))
    np.testing.assert_allclose(big.inertia_kgm2, s_ * base.inertia_kgm2, rtol=1e-12)
    np.testing.assert_allclose(big.damping_nms_per_rad, s_ * base.damping_nms_per_rad,
                               rtol=1e-12)
    assert len(base.clearances) == 4  # pawl, final drive and the two tyre knees
    for state in itertools.product((-1, 0, 1), repeat=len(base.clearances)):
        k0 = base.contact_stiffness(state)
        np.testing.assert_allclose(big.contact_stiffness(state), s_ * k0, rtol=1e-12,
                                   atol=1e-12 * float(np.abs(k0).max()))
        # the closed flanks' lash offsets: a torque that is the same on both rigs
        off0 = base.contact_offset_torque(state)
        np.testing.assert_allclose(big.contact_offset_torque(state), off0, rtol=1e-12,
                                   atol=1e-12 * max(float(np.abs(off0).max()), 1.0))
    runs = []
    for s in (base, big):
        setup = build_experiment("mass-release-1", s)
        runs.append(solve(s, setup, t_eval_s=np.linspace(0.0, setup.duration_s, 1201)))
    assert runs[0].friction_states.size > 1  # it sticks and slips: friction is in the claim
    for name, y in runs[0].channels.items():
        # exact solver, no impacts: round-off (1e-11 of the range), far below the 27 % a
        # broken symmetry would leave
        np.testing.assert_allclose(runs[1].channels[name] * s_, y, rtol=0,
                                   atol=1e-8 * float(np.ptp(y)), err_msg=name)
