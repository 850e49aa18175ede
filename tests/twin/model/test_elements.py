"""Element library and assembly against closed-form results."""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import ModelError
from twin.model.elements import (
    Assembler,
    ClearanceElement,
    Inertia,
    InertialDamper,
    LinearContact,
    Shaft,
    ShaftDamper,
    ShaftSpring,
    gear_mesh,
    grounded_contact,
)
from twin.model.modal import modal_analysis


def _hz(omega: float) -> float:
    return omega / (2 * np.pi)


def test_single_inertia_on_grounded_spring() -> None:
    j, k = 0.37, 4.1e4
    s = Assembler(("a",)).add(Inertia(0, j), ShaftSpring(0, None, k)).build("one")
    r = modal_analysis(s)
    assert r.modes[0].frequency_hz == pytest.approx(_hz(np.sqrt(k / j)), rel=1e-12)
    assert not r.modes[0].rigid


def test_single_dof_damping_ratio_closed_form() -> None:
    j, k, c = 2.0, 8.0e3, 12.0
    s = Assembler(("a",)).add(Inertia(0, j), ShaftSpring(0, None, k), ShaftDamper(0, None, c))
    m = modal_analysis(s.build("one")).modes[0]
    zeta = c / (2 * np.sqrt(k * j))
    assert m.damping_ratio == pytest.approx(zeta, rel=1e-9)
    assert m.damped_frequency_hz == pytest.approx(m.frequency_hz * np.sqrt(1 - zeta**2), rel=1e-9)


def test_two_inertias_on_a_spring() -> None:
    j1, j2, k = 0.5, 2.0, 1.0e4
    s = Assembler(("a", "b")).add(Inertia(0, j1), Inertia(1, j2), ShaftSpring(0, 1, k))
    r = modal_analysis(s.build("two"), ())
    rigid, elastic = r.modes
    assert rigid.rigid and rigid.frequency_hz == 0.0
    assert rigid.shape == pytest.approx((1.0, 1.0))
    assert elastic.frequency_hz == pytest.approx(_hz(np.sqrt(k * (j1 + j2) / (j1 * j2))), rel=1e-12)
    # momentum is conserved in the elastic mode: j1 phi1 + j2 phi2 = 0
    assert elastic.shape[1] / elastic.shape[0] == pytest.approx(-j1 / j2, rel=1e-10)


def test_gear_pair_matrix_is_eq14() -> None:
    r1, r2, km = 0.03, 0.1, 5e8
    asm = Assembler(("p", "g")).add(gear_mesh(0, 1, r1, r2, km))
    expected = np.array([[r1**2 * km, -r1 * r2 * km], [-r1 * r2 * km, r2**2 * km]])
    np.testing.assert_allclose(asm.stiffness, expected, rtol=1e-15)
    reversing = Assembler(("p", "g")).add(gear_mesh(0, 1, r1, r2, km, reverses=True))
    assert reversing.stiffness[0, 1] == pytest.approx(r1 * r2 * km)


def test_gear_pair_reflected_inertia() -> None:
    """Pinion on a grounded shaft driving a gear: exact 2-DOF roots and the stiff-mesh limit."""
    j1, j2, ks, r1, r2 = 0.004, 0.06, 3.0e4, 0.029, 0.1

    def lowest(km: float) -> tuple[float, list[float]]:
        s = Assembler(("pinion", "gear")).add(
            Inertia(0, j1), Inertia(1, j2), ShaftSpring(0, None, ks), gear_mesh(0, 1, r1, r2, km)
        )
        r = modal_analysis(s.build("gear"))
        return r.modes[0].frequency_hz, [m.frequency_hz for m in r.modes]

    km = 5e8
    # det(K - w^2 M) = 0: j1 j2 w^4 - (j1 r2^2 km + j2 (ks + r1^2 km)) w^2 + ks r2^2 km = 0
    roots = np.sort(
        np.roots([j1 * j2, -(j1 * r2**2 * km + j2 * (ks + r1**2 * km)), ks * r2**2 * km])
    )
    _, both = lowest(km)
    np.testing.assert_allclose(both, np.sqrt(roots) / (2 * np.pi), rtol=1e-10)
    # rigid mesh: the gear reflects to the pinion as j2 (r1/r2)^2
    f_stiff, _ = lowest(1e14)
    j_eq = j1 + j2 * (r1 / r2) ** 2
    assert f_stiff == pytest.approx(_hz(np.sqrt(ks / j_eq)), rel=1e-6)


def test_grounded_contact_frequency() -> None:
    j, r, k = 0.012, 0.0605, 2e8
    s = Assembler(("ring",)).add(Inertia(0, j), grounded_contact(0, r, k, sign=-1.0))
    assert s.stiffness[0, 0] == pytest.approx(k * r**2)
    f = modal_analysis(s.build("pawl")).modes[0].frequency_hz
    assert f == pytest.approx(_hz(r * np.sqrt(k / j)), rel=1e-12)


def test_clearance_element_leaves_k_and_closes_in_contact() -> None:
    j, r, k, lash = 0.012, 0.0605, 2e8, 3.8e-3
    contact = grounded_contact(0, r, k, sign=-1.0, damping_ns_per_m=7.0)
    s = (
        Assembler(("ring",))
        .add(Inertia(0, j), ClearanceElement("pawl", contact, lash))
        .build("gap")
    )
    assert s.stiffness_nm_per_rad[0, 0] == 0.0 and s.damping_nms_per_rad[0, 0] == 0.0
    (c,) = s.clearances
    assert (c.name, c.dofs, c.coefficients_m, c.lash_m) == ("pawl", (0, None), (-r, 0.0), lash)
    assert c.contact_damping_ns_per_m == 7.0
    closed = modal_analysis(s, (1,)).modes[0]
    assert closed.frequency_hz == pytest.approx(_hz(r * np.sqrt(k / j)), rel=1e-12)
    assert closed.damping_ratio == pytest.approx(7.0 * r**2 / (2 * np.sqrt(k * r**2 * j)), 1e-9)
    opened = modal_analysis(s, (0,)).modes[0]
    assert opened.rigid and opened.frequency_hz == 0.0


def test_inertial_damper_is_diagonal_only() -> None:
    asm = Assembler(("a", "b")).add(InertialDamper(1, 400.0), ShaftDamper(0, 1, 2.0))
    np.testing.assert_allclose(asm.damping, [[2.0, -2.0], [-2.0, 402.0]])


def test_assembly_errors() -> None:
    with pytest.raises(ModelError, match="must be positive"):
        Assembler(("a",)).add(Inertia(0, -1.0))
    with pytest.raises(ModelError, match="without inertia: b"):
        Assembler(("a", "b")).add(Inertia(0, 1.0), ShaftSpring(0, 1, 1.0)).build("x")
    with pytest.raises(ModelError, match="out of range"):
        Assembler(("a",)).add(ShaftSpring(0, 3, 1.0))
    with pytest.raises(ModelError, match="duplicate clearance"):
        c = grounded_contact(0, 0.1, 1.0)
        Assembler(("a",)).add(ClearanceElement("x", c, 0.1), ClearanceElement("x", c, 0.1))
    with pytest.raises(ModelError, match="lash"):
        Assembler(("a",)).add(ClearanceElement("x", grounded_contact(0, 0.1, 1.0), -0.1))
    with pytest.raises(ModelError, match="duplicate coordinate"):
        Assembler(("a", "a"))


def test_shaft_element_is_eq13() -> None:
    """Spring, damper and the shaft's own inertia lumped half on each end."""
    asm = Assembler(("a", "b")).add(Shaft(0, 1, 5e3, 2.0, 0.02))
    np.testing.assert_allclose(asm.stiffness, [[5e3, -5e3], [-5e3, 5e3]])
    np.testing.assert_allclose(asm.damping, [[2.0, -2.0], [-2.0, 2.0]])
    np.testing.assert_allclose(asm.inertia, np.diag([0.01, 0.01]))


def test_three_coordinate_contact() -> None:
    """A planetary-style mesh x = r_s th_s - r_p th_p - r_c th_c stamps k g g^T."""
    g = np.array([0.03, -0.015, -0.045])
    contact = LinearContact((0, 1, 2), tuple(g), 2e8)
    asm = Assembler(("sun", "planet", "carrier")).add(contact)
    np.testing.assert_allclose(asm.stiffness, 2e8 * np.outer(g, g), rtol=1e-15)
    with pytest.raises(ModelError, match="one or two coordinates"):
        Assembler(("sun", "planet", "carrier")).add(ClearanceElement("x", contact, 1e-4))
