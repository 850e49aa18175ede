"""Gear-set matrix elements against the mesh kinematics (eq. 7, 9, 10) and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from twin.errors import ModelError
from twin.model.elements import Assembler, Inertia, gear_mesh
from twin.model.modal import modal_analysis
from twin.powertrain.gearsets import FinalDriveDifferential, FlywheelShaft, RavigneauxSet

R_FS, R_SP, R_LP, R_RS = 0.029, 0.012, 0.018, 0.034
R_R = R_RS + 2 * R_LP
K_SP, K_LP, K_RS, K_R = 5.2e8, 4.1e8, 3.6e8, 3.3e8


def _planetary(n_planets: int = 3) -> RavigneauxSet:
    return RavigneauxSet(
        dofs=(0, 1, 2, 3, 4, 5),
        forward_sun_radius_m=R_FS,
        short_pinion_radius_m=R_SP,
        long_pinion_radius_m=R_LP,
        rear_sun_radius_m=R_RS,
        ring_radius_m=R_R,
        inertia_forward_sun_kgm2=4e-3,
        inertia_short_pinion_kgm2=2e-5,
        inertia_long_pinion_kgm2=6e-5,
        inertia_rear_sun_kgm2=2e-3,
        inertia_carrier_kgm2=6e-3,
        inertia_ring_kgm2=1.5e-2,
        mesh_stiffness_n_per_m=(K_SP, K_LP, K_RS, K_R),
        n_planets=n_planets,
    )


def _eig(inertia: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    w2 = scipy.linalg.eigh(stiffness, inertia, eigvals_only=True)
    return np.where(np.abs(w2) < 1e-9 * np.max(np.abs(w2)), 0.0, w2)


def test_planetary_energy_is_the_sum_of_eq7_mesh_energies() -> None:
    """theta^T K theta = 3 sum_m k_m x_m^2 with x_m written out from eq. 7 (independently)."""
    _, k = _planetary().local_matrices()
    rng = np.random.default_rng(7)
    for _ in range(5):
        fs, sp, lp, rs, cr, r = th = rng.normal(size=6)
        x_sp = fs * R_FS + sp * R_SP - cr * (R_FS + R_SP)
        x_lp = -lp * R_LP - sp * R_SP + cr * (R_LP + R_SP)
        x_rs = lp * R_LP + rs * R_RS - cr * (R_LP + R_RS)
        x_r = lp * R_LP + cr * (R_LP + R_RS) - r * R_R
        energy = 3 * (K_SP * x_sp**2 + K_LP * x_lp**2 + K_RS * x_rs**2 + K_R * x_r**2)
        assert th @ k @ th == pytest.approx(energy, rel=1e-12)


def test_planetary_matrix_entries_agree_with_the_legible_eq8b_entries() -> None:
    inertia, k = _planetary().local_matrices()
    np.testing.assert_allclose(np.diag(inertia), [4e-3, 3 * 2e-5, 3 * 6e-5, 2e-3, 6e-3, 1.5e-2])
    expect = {
        (0, 0): 3 * R_FS**2 * K_SP,
        (0, 1): 3 * R_FS * R_SP * K_SP,
        (0, 4): -3 * R_FS * (R_FS + R_SP) * K_SP,
        (1, 1): 3 * R_SP**2 * (K_SP + K_LP),
        (1, 2): 3 * R_SP * R_LP * K_LP,
        (2, 2): 3 * R_LP**2 * (K_LP + K_RS + K_R),
        (2, 3): 3 * R_LP * R_RS * K_RS,
        (3, 4): -3 * R_RS * (R_LP + R_RS) * K_RS,
        (4, 4): 3 * ((R_FS + R_SP) ** 2 * K_SP + (R_SP + R_LP) ** 2 * K_LP
                     + (R_LP + R_RS) ** 2 * (K_RS + K_R)),
        (5, 5): 3 * R_R**2 * K_R,
        (0, 2): 0.0, (0, 3): 0.0, (0, 5): 0.0, (1, 3): 0.0, (1, 5): 0.0, (3, 5): 0.0,
    }  # fmt: skip
    for (i, j), v in expect.items():
        assert k[i, j] == pytest.approx(v, rel=1e-12, abs=1e-6)
        assert k[j, i] == k[i, j]


def test_planetary_symmetric_psd_two_zero_and_four_elastic_eigenvalues() -> None:
    inertia, k = _planetary().local_matrices()
    assert np.array_equal(k, k.T)
    assert np.linalg.eigvalsh(k).min() > -1e-9 * np.abs(k).max()
    w2 = _eig(inertia, k)
    assert (w2 == 0).sum() == 2 and (w2 > 0).sum() == 4


@pytest.mark.parametrize("held", range(6))
def test_planetary_one_coordinate_held_four_elastic_one_rigid(held: int) -> None:
    inertia, k = _planetary().local_matrices()
    keep = [i for i in range(6) if i != held]
    w2 = _eig(inertia[np.ix_(keep, keep)], k[np.ix_(keep, keep)])
    assert (w2 == 0).sum() == 1 and (w2 > 0).sum() == 4


def test_planetary_rigid_motions_are_the_willis_ratios() -> None:
    """Carrier held: the ring turns r_fs / r_r of the forward sun (two external meshes and one
    internal keep the sense); rear sun turns -r_r / r_rs of the ring."""
    _, k = _planetary().local_matrices()
    keep = [0, 1, 2, 3, 5]  # carrier (4) held
    null = scipy.linalg.null_space(k[np.ix_(keep, keep)], rcond=1e-10)
    assert null.shape[1] == 1
    fs, _, _, rs, r = null[:, 0]
    assert r / fs == pytest.approx(R_FS / R_R, rel=1e-9)
    assert rs / r == pytest.approx(-R_R / R_RS, rel=1e-9)


def test_planetary_branches_scale_stiffness_and_pinion_inertia() -> None:
    i1, k1 = _planetary(1).local_matrices()
    i3, k3 = _planetary(3).local_matrices()
    np.testing.assert_allclose(k3, 3 * k1, rtol=1e-13)
    assert i3[1, 1] == pytest.approx(3 * i1[1, 1]) and i3[0, 0] == i1[0, 0]


def test_planetary_rejects_a_ring_that_does_not_fit() -> None:
    bad = _planetary()
    bad = RavigneauxSet(**{**bad.__dict__, "ring_radius_m": R_R * 1.1})
    with pytest.raises(ModelError, match="ring_radius_m"):
        bad.local_matrices()


RP, RRING, RSP, RS = 0.029, 0.1, 0.02, 0.03
K_HYP, K_SPI = 5e8, 3e8


def _diff() -> FinalDriveDifferential:
    return FinalDriveDifferential(
        dofs=(0, 1, 2, 3, 4, 5), pinion_radius_m=RP, ring_radius_m=RRING, spider_radius_m=RSP,
        side_gear_radius_m=RS, inertia_pinion_kgm2=4e-3, inertia_ring_kgm2=6e-2,
        inertia_spider_kgm2=2e-4, inertia_side_gear_kgm2=1e-3, hypoid_mesh_n_per_m=K_HYP,
        spider_mesh_n_per_m=K_SPI,
    )  # fmt: skip


def test_differential_matrix_entries_and_psd() -> None:
    inertia, k = _diff().local_matrices()
    assert np.array_equal(k, k.T)
    assert np.linalg.eigvalsh(k).min() > -1e-9 * np.abs(k).max()
    np.testing.assert_allclose(np.diag(inertia), [4e-3, 6e-2, 2e-4, 1e-3, 2e-4, 1e-3])
    expect = {
        (0, 0): RP**2 * K_HYP, (0, 1): -RP * RRING * K_HYP,
        (1, 1): RRING**2 * K_HYP + 4 * RS**2 * K_SPI,
        (2, 2): 2 * RSP**2 * K_SPI, (2, 3): RSP * RS * K_SPI, (2, 5): -RSP * RS * K_SPI,
        (3, 4): -RS * RSP * K_SPI, (4, 5): RSP * RS * K_SPI, (4, 4): 2 * RSP**2 * K_SPI,
        (2, 4): 0.0, (3, 5): 0.0, (0, 2): 0.0,
    }  # fmt: skip
    for (i, j), v in expect.items():
        assert k[i, j] == pytest.approx(v, rel=1e-12, abs=1e-6)


def test_differential_null_space_is_rotation_and_differential_action() -> None:
    inertia, k = _diff().local_matrices()
    w2 = _eig(inertia, k)
    assert (w2 == 0).sum() == 2 and (w2 > 0).sum() == 4
    rotation = np.array([RRING / RP, 1.0, 0.0, 1.0, 0.0, 1.0])
    # one side gear forward, the other back, the case still, spiders spinning on their pins
    action = np.array([0.0, 0.0, -RS / RSP, 1.0, RS / RSP, -1.0])
    for v in (rotation, action):
        assert np.linalg.norm(k @ v) <= 1e-12 * np.linalg.norm(k) * np.linalg.norm(v)


def test_differential_with_spiders_grounded_turns_side_gears_with_the_case() -> None:
    inertia, k = _diff().local_matrices()
    keep = [0, 1, 3, 5]
    w2 = _eig(inertia[np.ix_(keep, keep)], k[np.ix_(keep, keep)])
    assert (w2 == 0).sum() == 1 and (w2 > 0).sum() == 3
    null = scipy.linalg.null_space(k[np.ix_(keep, keep)], rcond=1e-10)[:, 0]
    pinion, _ring, left, right = null / null[1]
    assert (pinion, left, right) == pytest.approx((RRING / RP, 1.0, 1.0), rel=1e-9)


def test_flywheel_shaft_element_eq10_corrected() -> None:
    n, k, ja, jb = 0.323 / 0.45, 1.1e6, 150.0, 140.0
    fs = FlywheelShaft(0, 1, 0.323, 0.45, ja, jb, k)
    inertia, stiffness = fs.local_matrices()
    assert fs.n_eff == pytest.approx(n)
    np.testing.assert_allclose(inertia, n**2 * np.diag([ja, jb]))
    np.testing.assert_allclose(stiffness, n**2 * k * np.array([[1, -1], [-1, 1]]))
    assert stiffness @ np.ones(2) == pytest.approx(np.zeros(2), abs=1e-6)  # the vehicle rolls


def test_flywheel_shaft_equals_rigid_roller_limit_of_explicit_flywheels() -> None:
    """Two tyres each rolling on its own flywheel (explicit coordinates, very stiff roller
    contacts), flywheels joined by the shaft: the twisting mode tends to the element's."""
    rt, rf, jt, jf, k = 0.323, 0.45, 0.6, 150.0, 1.1e6
    n = rt / rf
    elem = Assembler(("tl", "tr")).add(
        Inertia(0, jt), Inertia(1, jt), FlywheelShaft(0, 1, rt, rf, jf, jf, k)
    )
    j_eff = jt + n**2 * jf
    f_elem = modal_analysis(elem.build("element"), ()).modes[1].frequency_hz
    assert f_elem == pytest.approx(np.sqrt(2 * n**2 * k / j_eff) / (2 * np.pi), rel=1e-12)
    from twin.model.elements import ShaftSpring

    explicit = Assembler(("tl", "fl", "fr", "tr")).add(
        Inertia(0, jt), Inertia(1, jf), Inertia(2, jf), Inertia(3, jt),
        gear_mesh(0, 1, rt, rf, 1e13), gear_mesh(3, 2, rt, rf, 1e13), ShaftSpring(1, 2, k),
    )  # fmt: skip
    f_explicit = modal_analysis(explicit.build("explicit"), ()).modes[1].frequency_hz
    assert f_explicit == pytest.approx(f_elem, rel=1e-4)


def test_elements_stamp_into_an_assembly() -> None:
    asm = Assembler(tuple(f"q{i}" for i in range(8)))
    p = _planetary()
    p = RavigneauxSet(**{**p.__dict__, "dofs": (2, 3, 4, 5, 6, 7)})
    asm.add(p, Inertia(0, 1.0), Inertia(1, 1.0))
    inertia, k = p.local_matrices()
    idx = np.ix_(range(2, 8), range(2, 8))
    np.testing.assert_allclose(asm.stiffness[idx], k)
    np.testing.assert_allclose(asm.inertia[idx], inertia)
    assert not asm.stiffness[:2].any()
