"""Dry friction with stiction in the exact solver, against closed forms.

Every reference below is derived in the test: a mass on a spring with Coulomb friction moves on
half cosines about +-F/k, each turning point 2 F/k closer to the origin (4 F/k per cycle), at the
undamped frequency, and stops at the first turning point inside the stiction band |x| <= F_s/k.
The closed-form cases run on both loops of the exact solver (numpy and compiled).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.analysis.cycles import simulated_cycles
from twin.errors import ModelError
from twin.experiments.registry import build_experiment
from twin.model.paramfile import DEFAULT_RIG_PARAMS, params_from_mapping, read_toml
from twin.model.rig import build_rig
from twin.model.system import Channel, Friction, System
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import Inputs, solve


@pytest.fixture(params=["numpy", "numba"])
def backend(request: pytest.FixtureRequest) -> str:
    if request.param == "numba":
        pytest.importorskip("numba", exc_type=ImportError)
    return str(request.param)


def _osc(m: float, k: float, f: float, fs: float) -> System:
    return System("osc", ("x",), np.array([[m]]), np.zeros((1, 1)), np.array([[k]]),
                  frictions=(Friction("rollers", (0, None), f, fs),))


def _coulomb_closed_form(t: np.ndarray, x0: float, m: float, k: float, f: float,
                         fs: float) -> tuple[np.ndarray, list[float], list[float]]:
    """x(t) of the oscillator released at rest from x0; turning times and positions."""
    w = math.sqrt(k / m)
    half = math.pi / w
    x = np.empty_like(t)
    t0, xn = 0.0, x0
    turns_t, turns_x = [0.0], [x0]
    while True:
        if abs(xn) * k <= fs:  # held: the spring force is within stiction
            x[t >= t0] = xn
            return x, turns_t, turns_x
        xc = math.copysign(f / k, xn)  # friction opposes the motion towards the origin
        sel = (t >= t0) & (t < t0 + half)
        x[sel] = xc + (xn - xc) * np.cos(w * (t[sel] - t0))
        t0, xn = t0 + half, 2.0 * xc - xn
        turns_t.append(t0)
        turns_x.append(xn)


@pytest.mark.parametrize("fs_ratio", [1.0, 1.5])
def test_coulomb_oscillator_decays_linearly_and_stops_in_the_band(fs_ratio: float,
                                                                  backend: str) -> None:
    m, k, f, x0 = 2.0, 800.0, 3.0, 0.102
    fs = fs_ratio * f
    sysm = _osc(m, k, f, fs)
    inp = Inputs(np.array([x0]), np.array([0.0]), np.array([0.0]), np.zeros((1, 1)))
    res = solve(sysm, inp, duration_s=2.5, dt_s=1e-3,
                exact_solver=ExactSolver(sysm, backend=backend))
    ref, turns_t, turns_x = _coulomb_closed_form(res.t_s, x0, m, k, f, fs)
    assert np.abs(res.theta_rad[0] - ref).max() < 1e-9 * x0
    # Amplitude drops 4 F/k per cycle (until the last half cycle, which starts inside 2 F/k);
    # the half period is the undamped one; the solver turns at those instants.
    amp = np.abs(turns_x)
    assert np.allclose(amp[:-3] - amp[2:-1], 4.0 * f / k, rtol=1e-12)
    assert np.allclose(np.diff(turns_t), math.pi * math.sqrt(m / k), rtol=1e-12)
    assert abs(turns_x[-1]) * k <= fs
    assert res.friction_t_s[1:] == pytest.approx(turns_t[1:], abs=1e-9)
    # x0 is chosen so that the last rest lies between F/k and F_s/k: stiction stops it one
    # half cycle earlier than pure Coulomb friction would.
    assert (len(turns_x) == 14) == (fs_ratio > 1.0)
    # The solver's stick/slip timeline: sliding down first, stuck for good at the last turn.
    assert res.friction_names == ("rollers",)
    assert list(res.friction_states[:, 0]) == [
        -1 if i % 2 == 0 else 1 for i in range(len(turns_x) - 1)] + [0]
    assert np.all(res.omega_rad_per_s[0][res.t_s > turns_t[-1] + 1e-9] == 0.0)


def test_stuck_until_the_torque_exceeds_stiction_then_slips_and_sticks_again(
    backend: str,
) -> None:
    m, k, f, fs = 1.5, 400.0, 2.0, 3.0
    t1, tq1, tq2 = 0.2, 2.9, 6.5  # 2.9 N m is held; 6.5 N m breaks it loose at t1
    sysm = _osc(m, k, f, fs)
    inp = Inputs(np.zeros(1), np.zeros(1), np.array([0.0, 0.1, t1]),
                 np.array([[0.0], [tq1], [tq2]]))
    res = solve(sysm, inp, duration_s=1.0, dt_s=1e-3,
                exact_solver=ExactSolver(sysm, backend=backend))
    x = res.theta_rad[0]
    assert np.all(x[res.t_s < t1] == 0.0)
    # Sliding: m x'' = T - F - k x from rest, a half cosine about (T - F)/k.
    w = math.sqrt(k / m)
    tend = t1 + math.pi / w
    sel = (res.t_s >= t1) & (res.t_s < tend)
    ref = (tq2 - f) / k * (1.0 - np.cos(w * (res.t_s[sel] - t1)))
    assert np.abs(x[sel] - ref).max() < 1e-12
    # At rest the spring and the torque need |k x - T| = |T - 2F| = 2.5 <= F_s: held there.
    x_end = 2.0 * (tq2 - f) / k
    assert np.abs(x[res.t_s > tend + 1e-9] - x_end).max() < 1e-12
    assert list(res.friction_states[:, 0]) == [0, 1, 0]
    assert res.friction_t_s[1:] == pytest.approx([t1, tend], abs=1e-9)


def test_friction_between_two_coordinates_locks_them_together(backend: str) -> None:
    m1, m2, f, fs, tq, v0 = 0.8, 1.7, 1.2, 1.6, 0.5, 3.0
    sysm = System("pair", ("a", "b"), np.diag([m1, m2]), np.zeros((2, 2)), np.zeros((2, 2)),
                  frictions=(Friction("clutch", (0, 1), f, fs),))
    inp = Inputs(np.zeros(2), np.array([v0, 0.0]), np.array([0.0]), np.array([[tq, 0.0]]))
    res = solve(sysm, inp, duration_s=3.0, dt_s=1e-3,
                exact_solver=ExactSolver(sysm, backend=backend))
    a1, a2 = (tq - f) / m1, f / m2  # while a slides ahead of b
    t_lock = v0 / (a2 - a1)
    v_lock = a2 * t_lock
    t = res.t_s
    before = t < t_lock
    assert np.abs(res.omega_rad_per_s[0, before] - (v0 + a1 * t[before])).max() < 1e-12
    assert np.abs(res.omega_rad_per_s[1, before] - a2 * t[before]).max() < 1e-12
    # Locked, the pair accelerates as one: b needs m2 tq / (m1 + m2) = 0.34 N m <= F_s.
    after = t > t_lock
    a = tq / (m1 + m2)
    vref = v_lock + a * (t[after] - t_lock)
    assert np.abs(res.omega_rad_per_s[:, after] - vref).max() < 1e-10
    assert np.ptp(res.theta_rad[0, after] - res.theta_rad[1, after]) < 1e-12
    assert res.friction_t_s[-1] == pytest.approx(t_lock, abs=1e-9)


def test_friction_model_errors_name_the_element() -> None:
    with pytest.raises(ModelError, match="rollers"):
        _osc(1.0, 1.0, 2.0, 1.0)  # stiction below the sliding torque


def test_rig_with_tyre_friction_exact_matches_radau_with_the_regularised_law() -> None:
    """Experiment I with Coulomb friction on both tyres: slips at the release, sticks again.

    The reference's tanh law of width v_b lets a held tyre creep and rounds each reversal; over a
    run of T seconds that moves a coordinate by less than v_b T (the creep bound).
    """
    data = read_toml(DEFAULT_RIG_PARAMS)
    data["friction"] = [{"coordinate": f"tyre_{s}", "torque_nm": 4.0} for s in ("left", "right")]
    rig = build_rig(params_from_mapping(data, "test"))
    band, dur = 1e-4, 0.4
    setup = build_experiment("mass-release-1", rig, duration_s=dur)
    a = solve(rig, setup, dt_s=5e-4)
    b = solve(rig, setup, solver="radau", dt_s=5e-4, max_step_s=1e-3, rtol=1e-7, atol=1e-12,
              friction_band_rad_per_s=band)
    states = a.friction_states
    # held at rest, slipping forward at the release, held again, then slipping back
    assert states[0].tolist() == [0, 0]
    assert {0, 1, -1} == set(states[:, 0].tolist()) == set(states[:, 1].tolist())
    assert np.abs(a.theta_rad - b.theta_rad).max() < band * dur
    for name in ("twist_axle_left", "twist_axle_right", "twist_output_shaft"):
        peak = np.abs(b.channels[name]).max()
        assert np.abs(a.channels[name] - b.channels[name]).max() < 1e-2 * peak


def test_per_cycle_damping_rises_with_coulomb_friction_as_the_closed_form_says() -> None:
    """Figure 19 for the twin: per-cycle damping ratios of a simulated response.

    With Coulomb friction the half-cycle ranges fall linearly, R_k = 2 x0 - (2k + 1) 2F/k, so
    the damping ratio of cycle k, from delta = ln(R_k / R_{k+2}), rises cycle by cycle; the
    frequency stays the undamped one.
    """
    m, k, f, x0 = 2.0, 800.0, 3.0, 0.102
    sysm = System("osc", ("x",), np.array([[m]]), np.zeros((1, 1)), np.array([[k]]),
                  channels=(Channel("x", (0,), (1.0,)),),
                  frictions=(Friction("rollers", (0, None), f, 1.5 * f),))
    inp = Inputs(np.array([x0]), np.array([0.0]), np.array([0.0]), np.zeros((1, 1)))
    res = solve(sysm, inp, duration_s=2.5, dt_s=2e-4)
    fit = simulated_cycles(res, "x", system=sysm)
    step = 2.0 * f / k
    ranges = [2.0 * x0 - (2 * j + 1) * step for j in range(13)]
    # the release at t = 0 is no extremum of the record: its first range is R_1
    delta = [math.log(ranges[j + 1] / ranges[j + 3])
             for j in range(len(fit.cycle_damping_ratio))]
    zeta = [d / math.sqrt(4 * math.pi**2 + d**2) for d in delta]
    assert len(zeta) >= 8
    # extrema are located by a parabola through samples: about (w dt)^2 relative
    assert fit.cycle_damping_ratio == pytest.approx(zeta, rel=1e-3)
    assert all(np.diff(fit.cycle_damping_ratio) > 0.0)
    assert fit.half_cycle_hz[:8] == pytest.approx([math.sqrt(k / m) / (2 * math.pi)] * 8,
                                                  rel=1e-4)
