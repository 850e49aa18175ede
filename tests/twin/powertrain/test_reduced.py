"""The reduced AT powertrain (at-powertrain): table 2 frequencies, table 3 damping, turbine drag."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.errors import ModelError, ParameterError
from twin.model.modal import Mode, modal_analysis
from twin.model.system import System
from twin.powertrain.models import get_model
from twin.powertrain.reduced import (
    AT_DOFS,
    AT_MODE_GROUPS,
    DEFAULT_AT_PARAMS,
    build_powertrain,
    load_powertrain_params,
    rigid_body_mode,
)

# Table 2, reduced model (second value of each pair, see twin.fit.reduced), Hz.
REDUCED_HZ = (6.41, 32.1, 33.0, 137.0, 247.0, 476.0, 1195.0, 1709.0, 2114.0)
# Table 3 damping ratios without / with the 2 N m s/rad turbine drag.
ZETA = (0.006, 0.051, 0.052, 0.038, 0.027, 0.025, 0.054, 0.018, 0.020)
ZETA_DRAG = (0.082, 0.051, 0.052, 0.038, 0.027, 0.025, 0.054, 0.018, 0.020)
# Reduced-model mode shapes of table 2, all nine elastic modes.
SHAPES = (
    (1.00, 0.99, 0.97, 0.66, 0.63, 0.60, 0.18, 0.05, 0.04, -0.01),
    (-0.18, -0.08, -0.03, -0.01, 0.08, 0.18, 0.06, 0.25, 1.00, 0.00),
    (-0.12, -0.05, -0.02, 0.00, 0.06, 0.13, 0.04, 1.00, -0.26, 0.00),
    (-0.09, 0.76, 0.96, 0.70, 0.86, 1.00, 0.29, 0.00, 0.00, 0.00),
    (0.02, -0.57, -0.33, -0.16, 0.39, 1.00, 0.30, 0.00, 0.00, 0.00),
    (0.00, -0.48, 0.95, 1.00, 0.46, -0.30, -0.11, 0.00, 0.00, 0.00),
    (0.00, 0.00, -0.04, -0.04, 1.00, 0.02, -0.05, 0.00, 0.00, 0.00),
    (0.00, 0.00, -0.02, 0.00, -0.85, 1.00, -0.16, 0.00, 0.00, 0.00),
    (0.00, 0.00, 1.00, 0.55, -0.13, 0.06, 0.00, 0.00, 0.00, 0.00),
)
NAMES = ("driveline shuffle", "axle left", "axle right", "transmission and driveline I",
         "transmission and driveline II", "transmission II", "propeller shaft I",
         "propeller shaft II", "transmission III")


def elastic(system: System) -> list[Mode]:
    return [m for m in modal_analysis(system, (1, 1)).modes if not m.rigid]


@pytest.fixture(scope="module")
def no_drag() -> System:
    return get_model("at-powertrain", turbine_drag_nms_per_rad=0.0)


@pytest.fixture(scope="module")
def with_drag() -> System:
    return get_model("at-powertrain")


def test_structure(with_drag: System) -> None:
    s = with_drag
    assert s.dof_names == AT_DOFS and s.n_dof == 10
    assert [c.name for c in s.clearances] == ["trans_mesh", "fd_mesh"]
    assert [c.lash_m for c in s.clearances] == [2.0e-3, 4.0e-3]
    v = s.require_vehicle()
    assert v.trans_ratio == 1.47 and v.fd_ratio == 3.45
    k = s.contact_stiffness((1, 1))
    np.testing.assert_array_equal(k, k.T)
    eig = np.linalg.eigvalsh(k)
    assert np.sum(np.abs(eig) < 1e-9 * eig.max()) == 1  # one zero eigenvalue (paper 5.2)
    # eq. 17 sparsity: the chain 1-7, ring to both hubs, both hubs to the tyre coordinate
    nz = {(i, j) for i in range(10) for j in range(i + 1, 10) if k[i, j] != 0.0}
    assert nz == {(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 7), (6, 8), (7, 9), (8, 9)}
    # mesh terms of eq. 14: -r3 r4 k3 with r4 = 1.47 r3
    c3 = s.clearance("trans_mesh")
    assert c3.coefficients_m[1] == pytest.approx(-1.47 * c3.coefficients_m[0])


def test_rigid_body_mode_ratios(with_drag: System) -> None:
    modes = modal_analysis(with_drag, (1, 1)).modes
    rigid = [m for m in modes if m.rigid]
    assert len(rigid) == 1
    shape = np.array(rigid[0].shape) / rigid[0].shape[0]
    np.testing.assert_allclose(shape, rigid_body_mode(with_drag), rtol=1e-9, atol=1e-12)
    # table 2 rigid-body column: 1.00 / 0.68 / 0.20
    np.testing.assert_allclose(shape, [1, 1, 1, .68, .68, .68, .20, .20, .20, .20], atol=0.005)


def test_table2_reduced_frequencies(no_drag: System, with_drag: System) -> None:
    for system in (no_drag, with_drag):
        f = np.array([m.frequency_hz for m in elastic(system)])
        np.testing.assert_allclose(f, REDUCED_HZ, rtol=0.03)


def mac(a: np.ndarray, b: np.ndarray) -> float:
    return float((a @ b) ** 2 / ((a @ a) * (b @ b)))


def test_table2_mode_shapes_first_eight(no_drag: System) -> None:
    # transmission III: see test_table2_mode_characters_all_nine
    for mode, ref in zip(elastic(no_drag)[:8], SHAPES[:8], strict=True):
        m = mac(np.array(mode.shape), np.array(ref))
        assert m > 0.95, (mode.frequency_hz, m)


def kinetic_group(shape: np.ndarray, j: np.ndarray) -> str:
    """The coordinate group of AT_MODE_GROUPS holding most of the mode's kinetic energy."""
    e = j * shape**2
    return max(AT_MODE_GROUPS, key=lambda g: float(e[list(AT_MODE_GROUPS[g])].sum()))


def test_table2_mode_characters_all_nine(no_drag: System) -> None:
    j = np.diag(no_drag.inertia_kgm2)
    modes = elastic(no_drag)
    assert len(modes) == len(SHAPES) == 9
    for mode, ref in zip(modes, SHAPES, strict=True):
        a, b = np.abs(np.array(mode.shape)), np.abs(np.array(ref))
        # leading entry: where the table has (nearly) its largest entry
        assert b[int(np.argmax(a))] >= 0.9 * b.max(), (mode.frequency_hz, mode.shape)
        # kinetic energy in the same part of the driveline as the table's shape
        assert kinetic_group(a, j) == kinetic_group(b, j), (mode.frequency_hz, mode.shape)
    # the two highest are not swapped: pinion against the UJ at 1.7 kHz, the driving gear at 2.1 kHz
    assert AT_DOFS[int(np.argmax(np.abs(modes[7].shape)))] == "fd_pinion"
    assert modes[7].shape[4] * modes[7].shape[5] < 0
    assert AT_DOFS[int(np.argmax(np.abs(modes[8].shape)))] == "trans_driving"
    # Transmission III's driven gear: table 2 has it in phase (0.55, UJ -0.13). The driven gear's
    # equation of motion then needs J_driven < k4 (a - b) / (a w^2) (mesh compressed, a < 1/n_T),
    # which the model's driven-gear inertia exceeds many times over, so its MAC is not asserted.
    a_t, b_t = 0.55, -0.13
    w = 2 * np.pi * modes[8].frequency_hz
    k4 = -no_drag.stiffness_nm_per_rad[3, 4]
    assert a_t < 1 / 1.47 and j[3] > 10 * k4 * (a_t - b_t) / (a_t * w**2)


def test_mode_names_follow_table2(no_drag: System) -> None:
    # twin.model.modal names modes by where their kinetic energy sits; where it uses table 2's words
    # (all but the three mixed transmission-and-driveline modes) they match the table
    names = [m.name for m in elastic(no_drag)]
    for k in (0, 1, 2, 5, 6, 7, 8):
        assert names[k] == NAMES[k], (k, names)


def test_table3_damping_without_drag(no_drag: System) -> None:
    z = np.array([m.damping_ratio for m in elastic(no_drag)])
    np.testing.assert_allclose(z, ZETA, rtol=0.05)


def test_turbine_drag_raises_first_mode_only(no_drag: System, with_drag: System) -> None:
    z0 = np.array([m.damping_ratio for m in elastic(no_drag)])
    z2 = np.array([m.damping_ratio for m in elastic(with_drag)])
    assert z2[0] == pytest.approx(ZETA_DRAG[0], abs=0.002)
    np.testing.assert_allclose(z2[1:], ZETA_DRAG[1:], rtol=0.05)
    # "leaving the rest": every other ratio moves by less than 0.05 percentage points
    assert np.abs(z2[1:] - z0[1:]).max() < 5e-4
    assert with_drag.damping_nms_per_rad[0, 0] - no_drag.damping_nms_per_rad[0, 0] == (
        pytest.approx(2.0))


def test_first_mode_damping_option() -> None:
    s = get_model("at-powertrain", first_mode_damping=0.025)
    assert elastic(s)[0].damping_ratio == pytest.approx(0.025, abs=1e-5)
    assert 0.0 < s.require_vehicle().turbine_drag_nms_per_rad < 2.0


@pytest.mark.parametrize(("gear", "ratio"), [(1, 2.393), (2, 1.47), (3, 1.0), (4, 0.677)])
def test_gears_table1(gear: int, ratio: float) -> None:
    s = get_model("at-powertrain", gear=gear)
    rigid = next(m for m in modal_analysis(s, (1, 1)).modes if m.rigid)
    assert rigid.shape[0] / rigid.shape[-1] == pytest.approx(ratio * 3.45, rel=1e-9)


def test_table1_ratio_option() -> None:
    s = get_model("at-powertrain", table1_ratio=True)
    assert s.require_vehicle().trans_ratio == 1.480


def test_bad_options_and_gear() -> None:
    with pytest.raises(ModelError, match=r"gear must be 1\.\.4"):
        get_model("at-powertrain", gear=5)
    with pytest.raises(ModelError, match="unknown option"):
        get_model("at-powertrain", with_bar=True)


def test_parameter_errors_name_file_and_key(tmp_path: Path) -> None:
    text = DEFAULT_AT_PARAMS.read_text(encoding="utf-8")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("fd_mesh_lash_m = 4.0e-3", "fd_mesh_lash_m = -1.0"))
    with pytest.raises(ParameterError, match=r"bad\.toml: key clearance\.fd_mesh_lash_m"):
        load_powertrain_params(bad)
    bad.write_text(text.replace("propshaft_nm_per_rad = ", "propshaft_nm_per_radx = "))
    with pytest.raises(ParameterError, match=r"unknown key stiffness\.propshaft_nm_per_radx"):
        load_powertrain_params(bad)
    bad.write_text(text.replace("trans_ratio = 1.47", 'trans_ratio = "2nd"'))
    with pytest.raises(ParameterError, match=r"geometry\.trans_ratio must be a number"):
        load_powertrain_params(bad)
    bad.write_text(text + "\n[extra]\n")
    with pytest.raises(ParameterError, match=r"unknown section \[extra\]"):
        load_powertrain_params(bad)


def test_build_from_params_matches_registry(with_drag: System) -> None:
    s = build_powertrain(load_powertrain_params())
    np.testing.assert_array_equal(s.stiffness_nm_per_rad, with_drag.stiffness_nm_per_rad)
    np.testing.assert_array_equal(s.damping_nms_per_rad, with_drag.damping_nms_per_rad)
