"""Solvers against closed-form solutions and against each other.

Every reference value below is derived analytically in the test (or by an independent scipy
integration at tight tolerance), never copied from a previous run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.errors import SolverError
from twin.model.system import Clearance, System
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import SOLVERS, Inputs, solve


def _one_dof(
    inertia: float, stiffness: float, damping: float = 0.0, clearances: tuple[Clearance, ...] = ()
) -> System:
    return System(
        "one", ("a",), np.array([[inertia]]), np.array([[damping]]), np.array([[stiffness]]),
        clearances=clearances,
    )


def _inputs(theta0: float, omega0: float, times: list[float] | None = None,
            torques: list[float] | None = None) -> Inputs:
    times = [0.0] if times is None else times
    torques = [0.0] * len(times) if torques is None else torques
    return Inputs(np.array([theta0]), np.array([omega0]), np.array(times),
                  np.array(torques, dtype=float)[:, None])


def test_single_inertia_on_spring_free_response() -> None:
    j, k = 0.8, 320.0
    w = math.sqrt(k / j)
    res = solve(_one_dof(j, k), _inputs(0.01, -0.3), duration_s=2.0, dt_s=1e-3)
    t = res.t_s
    expect = 0.01 * np.cos(w * t) - 0.3 / w * np.sin(w * t)
    assert np.abs(res.theta_rad[0] - expect).max() < 1e-12
    velocity = -0.01 * w * np.sin(w * t) - 0.3 * np.cos(w * t)
    assert np.abs(res.omega_rad_per_s[0] - velocity).max() < 1e-11
    # Frequency from the zero crossings: one period is 2 pi / w.
    zc = t[:-1][np.diff(np.sign(res.theta_rad[0])) != 0]
    assert np.diff(zc[::2]).mean() == pytest.approx(2 * math.pi / w, abs=2e-3)


def test_damped_oscillator_free_response() -> None:
    j, k, c = 1.5, 900.0, 6.0
    wn = math.sqrt(k / j)
    zeta = c / (2 * math.sqrt(k * j))
    wd = wn * math.sqrt(1 - zeta**2)
    x0, v0 = 0.02, 0.5
    res = solve(_one_dof(j, k, c), _inputs(x0, v0), duration_s=1.5, dt_s=5e-4)
    t = res.t_s
    a = (v0 + zeta * wn * x0) / wd
    expect = np.exp(-zeta * wn * t) * (x0 * np.cos(wd * t) + a * np.sin(wd * t))
    assert np.abs(res.theta_rad[0] - expect).max() < 1e-12


def test_piecewise_constant_torque_is_exact() -> None:
    """Step changes of torque: superposition of step responses of an undamped oscillator."""
    j, k = 2.0, 200.0
    w = math.sqrt(k / j)
    times, torques = [0.0, 0.13, 0.41], [5.0, -3.0, 1.0]
    res = solve(_one_dof(j, k), _inputs(0.0, 0.0, times, torques), duration_s=1.0, dt_s=1e-3)
    t = res.t_s
    expect = np.zeros_like(t)
    prev = 0.0
    for ti, tq in zip(times, torques, strict=True):
        on = t >= ti
        expect[on] += (tq - prev) / k * (1 - np.cos(w * (t[on] - ti)))
        prev = tq
    assert np.abs(res.theta_rad[0] - expect).max() < 1e-12


def test_rigid_bodies_undamped_and_damped() -> None:
    """No spring: a double integrator, and a body with damping to ground under a torque."""
    j, tq = 0.5, 2.0
    res = solve(_one_dof(j, 0.0), _inputs(0.1, -1.0, [0.0], [tq]), duration_s=2.0, dt_s=1e-2)
    t = res.t_s
    assert np.abs(res.theta_rad[0] - (0.1 - t + 0.5 * tq / j * t**2)).max() < 1e-12
    c = 3.0
    res = solve(_one_dof(j, 0.0, c), _inputs(0.1, -1.0, [0.0], [tq]), duration_s=2.0, dt_s=1e-2)
    vs = tq / c
    theta = 0.1 + vs * t + (-1.0 - vs) * (j / c) * (1 - np.exp(-c * t / j))
    assert np.abs(res.theta_rad[0] - theta).max() < 1e-12


def _stop(lash: float = 0.02, k_contact: float = 1e6, damping: float = 0.0) -> Clearance:
    return Clearance("stop", (0, None), (1.0, 0.0), k_contact, lash, damping)


def test_free_inertia_hits_a_stop_at_the_analytic_time() -> None:
    j, kc, lash, v0 = 0.5, 2e5, 0.02, 0.4
    sysm = _one_dof(j, 0.0, clearances=(_stop(lash, kc),))
    res = solve(sysm, _inputs(0.0, v0), duration_s=0.1, dt_s=1e-3)
    imp, sep = res.events[0], res.events[1]
    assert (imp.kind, imp.side) == ("impact", 1)
    assert imp.t_s == pytest.approx(0.5 * lash / v0, abs=1e-12)
    assert imp.rel_velocity_m_per_s == pytest.approx(v0, rel=1e-10)
    # Elastic contact: half a period of sqrt(kc/j), leaves with the reversed velocity.
    assert sep.kind == "separation"
    assert sep.t_s - imp.t_s == pytest.approx(math.pi / math.sqrt(kc / j), rel=1e-10)
    assert sep.rel_velocity_m_per_s == pytest.approx(-v0, rel=1e-9)
    # Then it flies to the other flank: lash / v0 later.
    assert res.events[2].side == -1
    assert res.events[2].t_s - sep.t_s == pytest.approx(lash / v0, rel=1e-10)


def test_two_sided_dead_zone_oscillator() -> None:
    """Spring-centred inertia between two stops: the impact sequence follows from energy."""
    j, k0, kc, lash, v0 = 0.5, 100.0, 1e6, 0.02, 1.0
    w, wc = math.sqrt(k0 / j), math.sqrt((k0 + kc) / j)
    amp = v0 / w  # free amplitude, kept by elastic contacts
    alpha = math.asin(0.5 * lash / amp)
    # Contact: oscillation about x* = kc (lash/2) / (k0 + kc) from x = lash/2 and back.
    xs = kc * 0.5 * lash / (k0 + kc)
    v1 = math.sqrt(v0**2 - w**2 * (0.5 * lash) ** 2)
    phi = math.atan2((0.5 * lash - xs) * wc, v1)
    t_contact = (math.pi - 2 * phi) / wc
    t_flight = 2 * alpha / w
    sysm = _one_dof(j, k0, clearances=(_stop(lash, kc),))
    # Output step 10 ms, much longer than a contact (about 2 ms): each contact starts and ends
    # between two output samples and must still be found.
    res = solve(sysm, _inputs(0.0, v0), duration_s=0.5, dt_s=1e-2)
    ev = res.events
    assert len(ev) > 20
    t_expect = alpha / w
    for i, e in enumerate(ev):
        side = 1 if (i // 2) % 2 == 0 else -1
        assert e.kind == ("impact" if i % 2 == 0 else "separation")
        assert e.side == side
        assert e.t_s == pytest.approx(t_expect, abs=1e-10)
        t_expect += t_contact if i % 2 == 0 else t_flight


def test_energy_is_conserved_through_impacts() -> None:
    """Undamped two-inertia gear pair with backlash, geared to a spring: energy stays put."""
    inertia = np.diag([0.3, 0.9])
    stiff = np.array([[400.0, 0.0], [0.0, 2500.0]])
    gear = Clearance("mesh", (0, 1), (0.05, -0.1), 4e7, 4e-4)
    sysm = System("pair", ("pinion", "wheel"), inertia, np.zeros((2, 2)), stiff, (gear,))
    inp = Inputs(np.array([0.0, 0.0]), np.array([6.0, 0.0]), np.array([0.0]), np.zeros((1, 2)))
    res = solve(sysm, inp, duration_s=1.0, dt_s=2e-4)
    assert len(res.impacts) >= 10
    th, om = res.theta_rad, res.omega_rad_per_s
    x = gear.displacement_m(th)
    pen = np.maximum(np.abs(x) - 0.5 * gear.lash_m, 0.0)
    energy = (0.5 * np.einsum("in,ij,jn->n", om, inertia, om)
              + 0.5 * np.einsum("in,ij,jn->n", th, stiff, th)
              + 0.5 * gear.stiffness_n_per_m * pen**2)
    assert np.abs(energy / energy[0] - 1).max() < 1e-9


def test_exact_matches_tight_radau_on_a_stop_problem() -> None:
    j, k0, lash = 0.5, 100.0, 0.02
    sysm = _one_dof(j, k0, 0.05, clearances=(_stop(lash, 1e5),))
    inp = _inputs(0.0, 1.0)
    a = solve(sysm, inp, duration_s=0.3, dt_s=1e-3)
    b = solve(sysm, inp, solver="radau", duration_s=0.3, dt_s=1e-3, rtol=1e-10, atol=1e-14)
    assert len(a.events) == len(b.events) > 6
    for ea, eb in zip(a.events, b.events, strict=True):
        assert (ea.element, ea.kind, ea.side) == (eb.element, eb.kind, eb.side)
        assert ea.t_s == pytest.approx(eb.t_s, abs=1e-8)
    assert np.abs(a.theta_rad - b.theta_rad).max() < 1e-8


@pytest.mark.parametrize("name", ["bdf", "lsoda"])
def test_other_reference_solvers_agree(name: str) -> None:
    sysm = _one_dof(0.5, 100.0, 0.05, clearances=(_stop(0.02, 1e5),))
    inp = _inputs(0.0, 1.0)
    a = solve(sysm, inp, duration_s=0.2, dt_s=1e-3)
    b = solve(sysm, inp, solver=name, duration_s=0.2, dt_s=1e-3, rtol=1e-9, atol=1e-13)
    assert [(e.kind, e.side) for e in a.events] == [(e.kind, e.side) for e in b.events]
    assert np.abs(a.theta_rad - b.theta_rad).max() < 1e-6


@pytest.mark.parametrize("solver", ["exact", "radau"])
def test_contact_damping_never_pulls(solver: str) -> None:
    j, kc, c, v0 = 0.5, 2e5, 60.0, 0.4
    sysm = _one_dof(j, 0.0, clearances=(_stop(0.02, kc, damping=c),))
    res = solve(sysm, _inputs(0.0, v0), solver=solver, duration_s=0.1, dt_s=1e-4, rtol=1e-9,
                atol=1e-13)
    # The damper dissipates but never pulls: the body leaves slower than it came, while in
    # contact it only decelerates, and where k (x - lash/2) + c x' < 0 the clipped force is
    # zero, so the velocity stays constant there.
    om = res.omega_rad_per_s[0]
    after = om[res.t_s > 0.06]
    assert 0.0 < -after[0] < v0
    x = res.gap("stop")
    idx = np.flatnonzero(x > 0.01)
    assert idx.size > 10 and np.all(np.diff(idx) == 1)  # one contact
    assert np.all(np.diff(om[idx]) <= 1e-12)
    pulling = (kc * (x[idx] - 0.01) + c * om[idx]) < 0.0
    assert pulling.sum() >= 2
    assert np.ptp(om[idx][pulling]) < 1e-7
    # The closed form of the contact phase: a damped oscillator about x = lash/2 entered at v0,
    # left when the force k d + c d' reaches zero (the exact solver's separation event).
    wn, zeta = math.sqrt(kc / j), c / (2.0 * math.sqrt(kc * j))
    wd = wn * math.sqrt(1.0 - zeta**2)
    t_in = 0.01 / v0
    tau = np.linspace(0.0, math.pi / wd, 200001)
    d = v0 / wd * np.exp(-zeta * wn * tau) * np.sin(wd * tau)
    dd = np.gradient(d, tau)
    k_sep = int(np.flatnonzero(kc * d + c * dd < 0.0)[0])
    v_out = dd[k_sep]
    assert after[0] == pytest.approx(v_out, rel=1e-3)
    if solver == "exact":
        sep = [e for e in res.events if e.kind == "separation" and e.t_s < 0.06]
        assert len([i for i in res.impacts if i.t_s < 0.06]) == 1 and len(sep) == 1
        assert sep[0].t_s == pytest.approx(t_in + tau[k_sep], abs=1e-5)


def test_contact_damping_exact_matches_radau_on_a_damped_dead_zone() -> None:
    """A spring-mass in a damped dead zone rings through many impacts; both solvers agree."""
    j, k, kc, c = 0.5, 40.0, 2e5, 30.0
    sysm = _one_dof(j, k, clearances=(
        Clearance("zone", (0, None), (1.0, 0.0), kc, 0.02, contact_damping_ns_per_m=c),))
    inp = _inputs(0.0, 0.9)
    a = solve(sysm, inp, duration_s=0.25, dt_s=1e-3)
    b = solve(sysm, inp, solver="radau", duration_s=0.25, dt_s=1e-3, rtol=1e-9, atol=1e-13)
    assert len(a.impacts) >= 4
    assert [(i.side, round(i.t_s, 5)) for i in a.impacts] == [
        (i.side, round(i.t_s, 5)) for i in b.impacts]
    assert np.abs(a.theta_rad - b.theta_rad).max() < 1e-7
    c_np = solve(sysm, inp, duration_s=0.25, dt_s=1e-3,
                 exact_solver=ExactSolver(sysm, backend="numpy"))
    assert [e.t_s for e in c_np.events] == pytest.approx([e.t_s for e in a.events], abs=1e-12)
    assert np.abs(c_np.theta_rad - a.theta_rad).max() < 1e-12
    # impacts_above drops the slow ones only
    v = sorted(abs(i.rel_velocity_m_per_s) for i in a.impacts)
    assert len(a.impacts_above(0.5 * (v[0] + v[1]))) == len(v) - 1


def test_rig_exact_matches_radau_through_the_clunk() -> None:
    """Experiment II up to just after the clunk (first separations near 0.45-0.54 s)."""
    from twin.experiments.registry import build_experiment
    from twin.powertrain.models import get_model

    rig = get_model("rig")
    setup = build_experiment("mass-release-2", rig, duration_s=0.56)
    a = solve(rig, setup, dt_s=5e-4)
    b = solve(rig, setup, solver="radau", dt_s=5e-4, max_step_s=1e-4, rtol=1e-8, atol=1e-13)
    assert {i.element for i in a.impacts} == {"parking_pawl", "final_drive"}
    assert len(a.impacts) == len(b.impacts)
    for ia, ib in zip(a.impacts, b.impacts, strict=True):
        assert (ia.element, ia.side) == (ib.element, ib.side)
        assert ia.t_s == pytest.approx(ib.t_s, abs=1e-7)
    for name in ("twist_axle_left", "twist_axle_right", "twist_output_shaft"):
        peak = np.abs(b.channels[name]).max()
        assert np.abs(a.channels[name] - b.channels[name]).max() < 1e-6 * peak


def test_bad_requests_are_solver_errors() -> None:
    sysm = _one_dof(1.0, 1.0)
    with pytest.raises(SolverError, match="unknown solver"):
        solve(sysm, _inputs(0.0, 0.0), solver="euler", duration_s=1.0)
    with pytest.raises(SolverError, match="shape"):
        solve(sysm, Inputs(np.zeros(2), np.zeros(2), np.array([0.0]), np.zeros((1, 2))),
              duration_s=1.0)
    with pytest.raises(SolverError, match="positive"):
        solve(sysm, _inputs(0.0, 0.0), duration_s=-1.0)
    assert set(SOLVERS) == {"exact", "radau", "bdf", "lsoda"}


def test_non_uniform_output_times_and_growing_modes() -> None:
    j, k = 0.8, 320.0
    w = math.sqrt(k / j)
    t_eval = np.sort(np.random.default_rng(3).uniform(0.0, 1.0, 300))
    res = solve(_one_dof(j, k), _inputs(0.01, 0.0), duration_s=1.0, t_eval_s=t_eval)
    assert np.array_equal(res.t_s, t_eval)
    assert np.abs(res.theta_rad[0] - 0.01 * np.cos(w * t_eval)).max() < 1e-12
    with pytest.raises(SolverError, match="growing modes"):
        solve(_one_dof(1.0, -5.0), _inputs(0.0, 0.1), duration_s=1.0)


@pytest.mark.timeout(120)
def test_rig_loose_radau_passes_grazing_separations() -> None:
    """At rtol 1e-6 the clunk has grazing separations; restarts must not re-find them forever."""
    from twin.experiments.registry import build_experiment
    from twin.powertrain.models import get_model

    rig = get_model("rig")
    setup = build_experiment("mass-release-2", rig, duration_s=0.6)
    a = solve(rig, setup)
    b = solve(rig, setup, solver="radau", max_step_s=1e-4, rtol=1e-6, atol=1e-10)
    assert abs(len(b.impacts) - len(a.impacts)) <= 0.2 * len(a.impacts)
    assert {i.element for i in b.impacts} == {"parking_pawl", "final_drive"}
