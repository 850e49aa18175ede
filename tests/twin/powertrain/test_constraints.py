"""Constraint transformation and the gear states of table 1 from the rigid-body mode."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from twin.errors import ModelError
from twin.model.elements import Assembler, ClearanceElement, Inertia, ShaftSpring, gear_mesh
from twin.model.modal import modal_analysis
from twin.model.system import System
from twin.powertrain.constraints import (
    ConstraintState,
    apply_constraints,
    constraint_transform,
    expand,
    rigid_body_modes,
    rigid_body_ratio,
)
from twin.powertrain.detailed import GEAR_STATES, build_detailed, load_detailed_params
from twin.powertrain.detailed_params import DetailedParams

# Table 1 of the paper: ratio input / output per gear.
TABLE1 = {1: 2.393, 2: 1.480, 3: 1.000, 4: 0.677}


@pytest.fixture(scope="module")
def params() -> DetailedParams:
    return load_detailed_params()


def _willis(p: DetailedParams, gear: int) -> float:
    """Closed-form Ravigneaux ratios (relative-to-carrier kinematics, written out here)."""
    fs, rs, r = (
        p.geometry_forward_sun_radius_m,
        p.geometry_rear_sun_radius_m,
        (p.geometry_ring_gear_radius_m),
    )
    return {
        1: r / fs,  # carrier held, forward sun in
        2: r * (fs + rs) / (fs * (r + rs)),  # rear sun held, forward sun in
        3: 1.0,  # two members joined: the set turns as a block
        4: r / (r + rs),  # rear sun held, carrier in
    }[gear]


def test_transform_joins_grounds_and_merges() -> None:
    t, names = constraint_transform(
        ("a", "b", "c", "d", "e"), joined=(("a", "c"), ("c", "d")), grounded=("b",)
    )
    assert names == ("a+c+d", "e")
    np.testing.assert_array_equal(t, [[1, 0], [0, 0], [1, 0], [1, 0], [0, 1]])
    with pytest.raises(ModelError, match="'z'"):
        constraint_transform(("a", "b"), joined=(("a", "z"),))
    with pytest.raises(ModelError, match="'z'"):
        constraint_transform(("a", "b"), grounded=("z",))


def test_joined_inertias_add_and_grounding_removes() -> None:
    """Two inertias joined on a grounded spring: w^2 = k / (J1 + J2); a third grounded."""
    j1, j2, j3, k = 0.3, 0.5, 0.7, 2.0e4
    s = Assembler(("a", "b", "c")).add(
        Inertia(0, j1), Inertia(1, j2), Inertia(2, j3),
        ShaftSpring(0, None, k), ShaftSpring(1, 2, 3.0e4),
    ).build("chain")  # fmt: skip
    c = apply_constraints(s, ConstraintState("x", joined=(("a", "b"),), grounded=("c",)))
    assert c.dof_names == ("a+b",)
    (mode,) = modal_analysis(c, ()).modes
    assert mode.frequency_hz == pytest.approx(np.sqrt((k + 3.0e4) / (j1 + j2)) / (2 * np.pi))
    np.testing.assert_array_equal(expand(c, np.array([2.0])), [2.0, 2.0, 0.0])


def test_clearances_and_channels_follow_the_transform() -> None:
    s = Assembler(("a", "b", "c")).add(
        Inertia(0, 1.0), Inertia(1, 1.0), Inertia(2, 1.0), ShaftSpring(0, 1, 1e4),
        ClearanceElement("mesh", gear_mesh(1, 2, 0.03, 0.1, 5e8), 1e-3),
    ).build("lash")  # fmt: skip
    c = apply_constraints(s, ConstraintState("join", joined=(("a", "b"),)))
    cl = c.clearance("mesh")
    assert cl.dofs == (0, 1) and cl.coefficients_m == pytest.approx((0.03, -0.1))
    theta = np.array([0.2, -0.4])
    assert cl.displacement_m(theta) == pytest.approx(
        s.clearance("mesh").displacement_m(expand(c, theta))
    )
    with pytest.raises(ModelError, match="mesh"):
        apply_constraints(s, ConstraintState("lock", grounded=("b", "c")))


def _null_mode_rtol(system: System) -> float:
    """Accuracy of a ratio read off the computed rigid-body mode: a symmetric eigensolver gets an
    eigenvector to about eps * ||K|| / gap, the gap being the lowest elastic eigenvalue (the
    rounding itself differs between BLAS kernels). 10x margin."""
    w2 = scipy.linalg.eigvalsh(system.stiffness_nm_per_rad, system.inertia_kgm2)
    scale = float(np.max(np.abs(w2)))
    gap = float(np.min(w2[w2 > 1e-9 * scale]))
    return 10 * np.finfo(float).eps * scale / gap


@pytest.mark.parametrize("gear", [1, 2, 3, 4])
def test_gear_ratio_from_the_rigid_body_mode(params: DetailedParams, gear: int) -> None:
    system = build_detailed(params, gear=gear, spiders_grounded=True)
    assert system.n_dof == 22
    assert rigid_body_modes(system).shape[1] == 1
    ratio = rigid_body_ratio(system, "clutch_drum", "ring_gear")
    rtol = _null_mode_rtol(system)
    assert rtol < 1e-6  # still a sharp check
    assert ratio == pytest.approx(_willis(params, gear), rel=rtol)
    # table 1; 2nd is kinematically tied to 1st and 4th in a Ravigneaux set
    # (r1 (r_fs + r_rs) / (r_r + r_rs) = 1.450 for 2.393 and 0.677): the table's 1.480 is 2 % off
    assert ratio == pytest.approx(TABLE1[gear], rel=0.021 if gear == 2 else 1e-3)
    # the turbine turns with the drum, the final drive and both wheels at the axle ratio
    assert rigid_body_ratio(system, "turbine", "clutch_drum") == pytest.approx(1.0, rel=rtol)
    assert rigid_body_ratio(system, "fd_pinion", "fd_ring") == pytest.approx(
        params.geometry_final_drive_ratio, rel=rtol
    )
    for side in ("side_gear_left", "side_gear_right", "tyre_left", "tyre_right"):
        assert rigid_body_ratio(system, side, "fd_ring") == pytest.approx(1.0, rel=rtol)


def test_second_ratio_is_tied_to_first_and_fourth(params: DetailedParams) -> None:
    """Eliminating the radii from the Willis ratios: i2 = i1 + i4 - i1 i4 (= 1.450 from table 1's
    2.393 and 0.677), so the radii take 1st and 4th exactly."""
    r = {g: _willis(params, g) for g in TABLE1}
    assert r[1] == pytest.approx(2.393, rel=1e-4) and r[4] == pytest.approx(0.677, rel=1e-4)
    assert r[2] == pytest.approx(r[1] + r[4] - r[1] * r[4], rel=1e-12)
    assert abs(r[2] / 1.480 - 1) < 0.021


@pytest.mark.parametrize("gear", [1, 2, 3, 4])
def test_gear_states_match_table1_coordinates(gear: int) -> None:
    """Table 1 by the paper's 1-based numbers: held and joined coordinates, 24 DOF."""
    from twin.powertrain.detailed import DETAILED_DOFS

    held = {1: {10}, 2: {5}, 3: set(), 4: {5}}[gear]
    joined = {1: {2, 4}, 2: {2, 4}, 3: {2, 3, 4}, 4: {2, 3}}[gear]
    st = GEAR_STATES[gear]
    assert {DETAILED_DOFS.index(n) + 1 for n in st.grounded} == held
    assert {DETAILED_DOFS.index(n) + 1 for g in st.joined for n in g} == joined
    t, _ = constraint_transform(DETAILED_DOFS, st.joined, st.grounded)
    assert t.shape == (26, 24)


def test_ratio_needs_one_rigid_mode(params: DetailedParams) -> None:
    free = build_detailed(params, gear=None, spiders_grounded=False)
    with pytest.raises(ModelError, match="rigid-body modes"):
        rigid_body_ratio(free, "clutch_drum", "ring_gear")
