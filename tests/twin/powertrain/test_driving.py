"""Driving-event inputs against their closed forms (paper eq. 18, 19 and the hill of 5.5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.powertrain import driving as drv

RAMP = drv.ThrottleRamp()
BRAKE = drv.BrakeEvent()
HILL = drv.Hill()
R_TYRE = 0.30


def test_throttle_eq18() -> None:
    t = np.array([0.0, 3.999, 4.0, 4.05, 4.1, 4.15, 4.2, 4.2001, 8.0])
    eta = drv.throttle(t, RAMP)
    # half-cosine from 0.1 to 0.05 over [4, 4.2]: 0.075 + 0.025 cos(pi (t - 4) / 0.2)
    expect = np.where(t < 4.0, 0.1, np.where(t > 4.2, 0.05,
                      0.075 + 0.025 * np.cos(math.pi * (t - 4.0) / 0.2)))
    np.testing.assert_allclose(eta, expect, rtol=0, atol=1e-15)
    assert eta[4] == pytest.approx(0.075)  # midpoint of the ramp: mean of the two settings
    # smooth: continuous with zero slope at both ends of the ramp
    h = 1e-6
    for t0 in (4.0 + h, 4.2 - h):
        slope = (drv.throttle(t0 + h, RAMP) - drv.throttle(t0 - h, RAMP)) / (2 * h)
        assert abs(float(slope)) < 1e-3
    dense = drv.throttle(np.linspace(3.9, 4.3, 4001), RAMP)
    assert np.all(np.diff(dense) <= 1e-15) and np.abs(np.diff(dense)).max() < 1e-4


def test_brake_eq19() -> None:
    t = np.array([3.99, 4.0, 4.25, 4.49999, 4.5, 4.75, 5.0, 5.5, 8.0])
    tb = drv.brake_torque(t, BRAKE)
    expect = [0.0, 0.0, 300.0, 600.0 * 0.49999 / 0.5, 0.0, 300.0, 600.0, 600.0, 600.0]
    np.testing.assert_allclose(tb, expect, rtol=1e-12, atol=1e-9)
    off = drv.brake_torque(t, drv.BrakeEvent(enabled=False))
    assert np.all(off == 0.0)


def test_hill_start_gradient_and_torque() -> None:
    x0 = drv.hill_position(0.0, R_TYRE, HILL)
    assert float(x0) == pytest.approx(-50.0)
    chi0 = float(drv.road_gradient_rad(x0, HILL))
    assert math.degrees(chi0) == pytest.approx(11.46, abs=0.005)  # paper 5.5
    tg = float(drv.gradient_torque_nm(x0, R_TYRE, 1500.0, 9.81, HILL))
    assert tg == pytest.approx(R_TYRE * 1500.0 * 9.81 * math.sin(0.2), rel=1e-12)
    # at the crest the gradient and its torque vanish; past it they assist the vehicle
    assert float(drv.road_gradient_rad(0.0, HILL)) == 0.0
    assert float(drv.gradient_torque_nm(10.0, R_TYRE, 1500.0, 9.81, HILL)) < 0.0


def test_hill_position_solves_rolling_ode() -> None:
    # dx/dtheta = r cos(chi(x)): central differences of the closed form against the right side
    th = np.linspace(0.0, 330.0, 3301)
    x = drv.hill_position(th, R_TYRE, HILL)
    dx = np.gradient(x, th)
    rhs = R_TYRE * np.cos(drv.road_gradient_rad(x, HILL))
    np.testing.assert_allclose(dx[1:-1], rhs[1:-1], rtol=0, atol=2e-7)
    assert np.all(np.diff(x) > 0)


def test_paper_recursion_converges_to_closed_form() -> None:
    # The paper's per-step update is explicit Euler of the same ODE: first-order convergence.
    errs = []
    for n in (200, 400, 800):
        th = np.linspace(0.0, 300.0, n + 1)
        x_step = drv.hill_position_stepwise(th, R_TYRE, HILL)
        errs.append(float(np.abs(x_step - drv.hill_position(th, R_TYRE, HILL)).max()))
    assert errs[0] < 0.05
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.1)
    assert errs[1] / errs[2] == pytest.approx(2.0, rel=0.1)


def test_hill_continues_straight_past_the_foot() -> None:
    c = 8 * HILL.height_m / HILL.width_m**2
    th_end = (math.asinh(math.tan(c * 50.0)) - math.asinh(math.tan(-c * 50.0))) / (c * R_TYRE)
    x = drv.hill_position(np.array([th_end, th_end + 10.0]), R_TYRE, HILL)
    assert x[0] == pytest.approx(50.0, abs=1e-9)
    assert x[1] - x[0] == pytest.approx(10.0 * R_TYRE * math.cos(0.2), rel=1e-12)
    assert float(drv.road_gradient_rad(60.0, HILL)) == pytest.approx(-0.2)


def test_engine_map_nodes_and_bilinear() -> None:
    em = drv.EngineMap()
    tab = np.array(em.torque_nm)
    for j, eta in enumerate(em.throttle):
        got = drv.engine_mean_torque_nm(np.array(em.speed_rad_per_s), eta, em)
        np.testing.assert_allclose(got, tab[j], rtol=0, atol=1e-12)
    # centre of a cell is the mean of its corners
    w = 0.5 * (em.speed_rad_per_s[2] + em.speed_rad_per_s[3])
    e = 0.5 * (em.throttle[1] + em.throttle[2])
    assert float(drv.engine_mean_torque_nm(w, e, em)) == pytest.approx(tab[1:3, 2:4].mean())
    # clamped outside the map
    assert float(drv.engine_mean_torque_nm(1000.0, 2.0, em)) == tab[-1, -1]
    # the event's operating points: about 90 N m on the hill, "practically zero" after the lift
    assert float(drv.engine_mean_torque_nm(220.0, 0.1, em)) == pytest.approx(88.0)
    assert abs(float(drv.engine_mean_torque_nm(215.0, 0.05, em))) < 20.0


def test_pulsation_orders() -> None:
    p = drv.Pulsation(phase_rad=(0.1, 0.2, 0.3))
    th = np.linspace(0.0, 20.0, 101)
    expect = sum(a * np.sin(j * th + ph) for j, a, ph in zip((3, 6, 9), (40.0, 15.0, 5.0),
                                                              (0.1, 0.2, 0.3), strict=True))
    np.testing.assert_allclose(drv.engine_pulsation_nm(th, p), expect, rtol=0, atol=1e-12)
    doubled = drv.engine_pulsation_nm(th, drv.Pulsation(phase_rad=(0.1, 0.2, 0.3), scale=2.0))
    np.testing.assert_allclose(doubled, 2 * expect, rtol=0, atol=1e-12)
