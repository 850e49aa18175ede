"""The shipped parameters reproduce the paper's reported modal results (rig-facts section 2).

Targets are the paper's numbers written out here, not values the code printed: frequencies within
±2 %, damping ratios within ±1.5 percentage points.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from twin.fit import rig as rig_fit
from twin.model.modal import ModalResult, modal_analysis
from twin.model.paramfile import DEFAULT_RIG_PARAMS, RigParams
from twin.model.rig import build_rig, load_rig_params

FREQ_RTOL = 0.02
ZETA_ATOL = 0.015


@pytest.fixture(scope="module")
def params() -> RigParams:
    return load_rig_params()


@pytest.fixture(scope="module")
def with_bar(params: RigParams) -> ModalResult:
    return modal_analysis(build_rig(params))


def test_first_mode_is_shuffle_at_1_44_hz(with_bar: ModalResult) -> None:
    first = with_bar.modes[0]
    assert first.name == "shuffle"
    assert first.frequency_hz == pytest.approx(1.44, rel=FREQ_RTOL)


def test_axle_modes_with_bar(with_bar: ModalResult) -> None:
    assert [m.name for m in with_bar.modes[1:3]] == ["axle left", "axle right"]
    assert with_bar.mode("axle left").frequency_hz == pytest.approx(17.1, rel=FREQ_RTOL)
    assert with_bar.mode("axle right").frequency_hz == pytest.approx(17.6, rel=FREQ_RTOL)


def test_axle_modes_without_bar(params: RigParams) -> None:
    r = modal_analysis(build_rig(params, with_bar=False))
    for name in ("axle left", "axle right"):
        f = r.mode(name).frequency_hz
        assert 32.0 * (1 - FREQ_RTOL) <= f <= 33.0 * (1 + FREQ_RTOL), (name, f)


def test_axle_damping_5_percent(with_bar: ModalResult) -> None:
    for name in ("axle left", "axle right"):
        assert with_bar.mode(name).damping_ratio == pytest.approx(0.05, abs=ZETA_ATOL)


def test_first_mode_damping_with_and_without_inertial_damping(
    params: RigParams, with_bar: ModalResult
) -> None:
    assert params.damping_tyre_inertial_each_nms_per_rad * 2 == pytest.approx(400.0)
    assert with_bar.mode("shuffle").damping_ratio == pytest.approx(0.14, abs=ZETA_ATOL)
    no_drag = build_rig(replace(params, damping_tyre_inertial_each_nms_per_rad=0.0))
    zeta = modal_analysis(no_drag).mode("shuffle").damping_ratio
    assert zeta == pytest.approx(0.003, abs=ZETA_ATOL)
    assert 0.001 < zeta < 0.006  # tighter: the tyre damper alone barely touches the first mode


def test_values_are_physically_plausible(params: RigParams) -> None:
    p = params
    # vehicle-equivalent inertia seen at the tyres is that of the paper's 1500 kg car
    n_eff = p.geometry_tyre_radius_m / p.geometry_flywheel_radius_m
    m_equiv = p.inertia_flywheel_kgm2 * n_eff**2 / p.geometry_tyre_radius_m**2
    assert m_equiv == pytest.approx(1500.0, rel=0.01)
    # bar + electromagnet inertia close to the point-mass estimate from the load geometry
    bar_length = 2 * p.load_torsion_bar_cg_arm_m
    estimate = (
        p.load_electromagnet_mass_kg * p.load_arm_length_m**2
        + p.load_torsion_bar_mass_kg * bar_length**2 / 3
    )
    assert p.inertia_torsion_bar_kgm2 == pytest.approx(estimate, rel=0.25)
    assert 0.29 <= p.geometry_tyre_radius_m <= 0.34
    assert 4e3 <= p.stiffness_axle_left_nm_per_rad < p.stiffness_axle_right_nm_per_rad <= 3e4
    assert 0.3 <= p.inertia_hub_kgm2 <= 1.5


def test_fit_report_agrees(params: RigParams) -> None:
    assert rig_fit.all_within_tolerance(params)
    assert rig_fit.main([]) == 0


def test_fit_recovers_targets_from_a_perturbed_start(params: RigParams, tmp_path: Path) -> None:
    start = replace(
        params,
        inertia_hub_kgm2=0.9,
        inertia_torsion_bar_kgm2=1.3,
        stiffness_axle_left_nm_per_rad=9000.0,
        stiffness_axle_right_nm_per_rad=11000.0,
        stiffness_tyre_nm_per_rad=22000.0,
        damping_tyre_nms_per_rad=60.0,
    )
    assert not rig_fit.all_within_tolerance(start)
    fitted, _ = rig_fit.fit(start)
    assert rig_fit.all_within_tolerance(fitted)
    # --write keeps the comments and the fixed values, and the file loads again
    f = tmp_path / "rig.toml"
    f.write_text(DEFAULT_RIG_PARAMS.read_text(encoding="utf-8"), encoding="utf-8")
    rig_fit.write_free_values(f, fitted)
    reloaded = load_rig_params(f)
    for name, _, _ in rig_fit.FREE:
        assert getattr(reloaded, name) == pytest.approx(getattr(fitted, name), rel=1e-5)
    assert reloaded.stiffness_parking_pawl_n_per_m == params.stiffness_parking_pawl_n_per_m
    assert f.read_text().count("#") == DEFAULT_RIG_PARAMS.read_text().count("#")
