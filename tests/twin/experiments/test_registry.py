"""The registered experiments: loads, initial equilibrium and the paper's qualitative outcomes."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from twin.errors import ExperimentError
from twin.experiments.registry import EXPERIMENTS, build_experiment, static_equilibrium
from twin.model.paramfile import ExtraClearanceSpec, RigOptions, StiffeningSpec
from twin.model.rig import build_rig, load_rig_params
from twin.model.system import Clearance, System
from twin.powertrain.models import get_model
from twin.solvers.integrate import solve


@pytest.fixture(scope="module")
def rig() -> System:
    return get_model("rig")


def test_registry_names() -> None:
    assert list(EXPERIMENTS) == ["mass-release-1", "mass-release-2", "rocking"]


def test_load_torques_follow_masses_arm_and_mean_load(rig: System) -> None:
    s = build_experiment("mass-release-2", rig, mass_left_kg=12.0, mass_right_kg=7.0,
                         arm_length_m=0.5, mean_load_torque_nm=20.0)
    assert rig.load is not None
    left, right = rig.load.dofs
    g = rig.load.g_m_per_s2
    assert s.torque_before_nm[left] == pytest.approx(-(20.0 + 12.0 * g * 0.5))
    assert s.torque_before_nm[right] == pytest.approx(-(20.0 + 7.0 * g * 0.5))
    assert s.torque_after_nm[left] == pytest.approx(-20.0)
    assert s.torque_after_nm[right] == pytest.approx(-20.0)
    others = np.delete(s.torque_before_nm, [left, right])
    assert np.all(others == 0.0)
    assert s.parameters["mass_left_kg"] == 12.0


def test_initial_state_is_the_loaded_piecewise_linear_equilibrium(rig: System) -> None:
    s = build_experiment("mass-release-2", rig)
    assert s.state0 == (1, 1)
    assert np.all(s.omega0_rad_per_s == 0.0)
    # Equilibrium with the contact law evaluated from the geometry alone (independent of the
    # state bookkeeping): K theta + sum_c g_c F_c(x_c) = T.
    resid = np.array(rig.stiffness_nm_per_rad) @ s.theta0_rad - s.torque_before_nm
    for c in rig.clearances:
        x = float(c.displacement_m(s.theta0_rad))
        assert x > 0.5 * c.lash_m  # taken up on the loaded flank
        resid += c.gap_vector(rig.n_dof) * c.stiffness_n_per_m * (x - 0.5 * c.lash_m)
    assert np.abs(resid).max() < 1e-8 * np.abs(s.torque_before_nm).max()


def test_static_equilibrium_open_and_closed_stop() -> None:
    """Spring-held inertia against a stop: a small torque leaves the gap open, a large closes it."""
    stop = Clearance("stop", (0, None), (1.0, 0.0), 1e6, 0.02)
    sysm = System("one", ("a",), np.eye(1), np.zeros((1, 1)), np.array([[100.0]]), (stop,))
    th, st = static_equilibrium(sysm, np.array([0.5]))
    assert st == (0,) and th[0] == pytest.approx(0.005)
    th, st = static_equilibrium(sysm, np.array([-3.0]))
    # 100 x + 1e6 (x + 0.01) = -3
    assert st == (-1,) and th[0] == pytest.approx((-3.0 - 1e4) / (100.0 + 1e6))


def test_the_contact_state_walk_finds_the_full_searchs_equilibrium() -> None:
    """Six clearances (pawl, final drive, two splines with their own part, two tyre kinks):
    the walk over contact states gives the equilibrium the search over all 3**6 states finds,
    for loads on either flank, small and large."""
    p = load_rig_params()
    system = build_rig(replace(p, options=RigOptions(
        extra_clearances=tuple(ExtraClearanceSpec(f"spline_{s}", f"axle_{s}", 0.45, 3e5, 0.004)
                               for s in ("left", "right")),
        tyre_stiffening=StiffeningSpec(4e-3, 8000.0))))
    assert len(system.clearances) == 6 and system.load is not None
    every = list(itertools.product((1, -1, 0), repeat=6))
    seen = set()
    for scale in (0.001, 0.3, 1.0, 3.0):
        for sign in (1.0, -1.0):
            for extra in (0.0, 300.0):
                t = np.zeros(system.n_dof)
                t[list(system.load.dofs)] = sign * scale * system.load.mean_load_torque_nm
                t[system.dof("tyre_left")] = extra  # winds the left tyre past its knee
                theta, state = static_equilibrium(system, t)
                th_all, st_all = static_equilibrium(system, t, states=every)
                assert state == st_all
                np.testing.assert_allclose(theta, th_all, rtol=1e-10, atol=1e-14)
                seen.add(state)
    assert len(seen) >= 3  # both flanks, and a tyre past its knee


def test_experiment_one_keeps_the_lashes_closed(rig: System) -> None:
    res = solve(rig, build_experiment("mass-release-1", rig))
    assert res.events == ()
    assert np.all(res.states == 1)
    # It does move: the released 5 kg set the axles swinging.
    assert np.ptp(res.channels["twist_axle_left"]) > 1e-3


def test_experiment_two_separates_pawl_and_final_drive(rig: System) -> None:
    res = solve(rig, build_experiment("mass-release-2", rig))
    seps = {e.element for e in res.events if e.kind == "separation"}
    assert seps == {"parking_pawl", "final_drive"}
    # Single-sided: every impact comes back onto the loaded flank.
    assert res.impacts and all(i.side == 1 for i in res.impacts)
    for i in res.impacts:
        assert i.rel_velocity_m_per_s > 0.0
    # The gap really leaves the contact band between separation and impact.
    pawl = rig.clearance("parking_pawl")
    assert res.gap("parking_pawl").min() < 0.5 * pawl.lash_m


def test_rocking_double_sided_then_single_sided(rig: System) -> None:
    s = build_experiment("rocking", rig)
    res = solve(rig, s)
    t_free = s.schedule_t_s[-1]
    assert t_free == pytest.approx(s.parameters["rock_cycles"] / s.parameters["rock_frequency_hz"])
    # Group the impacts after the hands let go into clunks (bursts more than 50 ms apart).
    clunks: list[list[int]] = []
    last = -1.0
    for i in res.impacts:
        if i.t_s <= t_free:
            continue
        if i.t_s - last > 0.05:
            clunks.append([])
        clunks[-1].append(i.side)
        last = i.t_s
    sides = [max(set(c), key=c.count) for c in clunks]
    # Double-sided first: a clunk on the far flank followed by one on the loaded flank ...
    assert -1 in sides
    first_minus = sides.index(-1)
    assert 1 in sides[first_minus:]
    # ... then single-sided: the last two clunks both on the loaded flank.
    assert len(sides) >= 3 and sides[-2:] == [1, 1]


def test_experiment_one_dies_out_by_the_end_of_the_third_cycle(rig: System) -> None:
    """Rig facts, experiment I: the motion dies out by the end of the first mode's 3rd cycle."""
    s = build_experiment("mass-release-1", rig, duration_s=4.0)
    res = solve(rig, s, dt_s=5e-4)
    theta_end, _ = static_equilibrium(rig, s.torque_after_nm)
    period_s = 1.0 / 1.44
    for name in ("twist_axle_left", "twist_axle_right", "twist_output_shaft"):
        ch = rig.channel(name)
        dev = np.abs(ch.evaluate(res.theta_rad) - float(ch.evaluate(theta_end)))
        step = dev[0]
        in_cycle = [float(dev[(res.t_s >= k * period_s) & (res.t_s < (k + 1) * period_s)].max())
                    for k in range(3)]
        assert in_cycle[0] == pytest.approx(step)
        assert in_cycle[0] > in_cycle[1] > in_cycle[2]
        assert float(dev[res.t_s >= 3 * period_s].max()) < 0.05 * step, name


def test_rocking_flat_in_lash_humps_on_the_load_side_spikes_at_contact(rig: System) -> None:
    """Rig facts, experiment III: flat stretches while the driveline passes through lash, larger
    humps on the side of the mean load, acceleration spikes where the flanks meet."""
    from twin.analysis.replay import angular_acceleration

    s = build_experiment("rocking", rig)
    res = solve(rig, s, dt_s=2.5e-4)
    x = rig.channel("twist_axle_left").evaluate(res.theta_rad)
    k = np.searchsorted(res.state_t_s, res.t_s, side="right") - 1
    open_ = (res.states[np.maximum(k, 0)] == 0).any(axis=1)
    peak = float(np.abs(x).max())
    # every stretch in lash longer than 20 ms is flat: its median twist a few % of the humps
    edges = np.flatnonzero(np.diff(np.r_[0, open_.astype(int), 0]))
    stretches = [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True)
                 if res.t_s[b - 1] - res.t_s[a] > 0.02]
    assert len(stretches) >= 6
    for a, b in stretches:
        assert float(np.median(np.abs(x[a:b]))) < 0.08 * peak, res.t_s[a]
    # the masses' side (+, the mean load's flank) carries the larger humps
    assert x.max() > 1.5 * -x.min() > 0
    # pinion acceleration: spikes within 1 ms of each impact, quiet elsewhere
    acc = np.abs(angular_acceleration(rig, s, res, np.arange(res.t_s.size))[
        rig.dof_names.index("fd_pinion")])
    near = np.zeros(res.t_s.size, dtype=bool)
    for imp in res.impacts:
        near |= np.abs(res.t_s - imp.t_s) < 1e-3
    assert float(acc[near].max()) > 10 * float(np.percentile(acc[~near], 99))


def test_bad_overrides(rig: System) -> None:
    with pytest.raises(ExperimentError, match="unknown experiment"):
        build_experiment("drop-test", rig)
    with pytest.raises(ExperimentError, match="unknown override"):
        build_experiment("mass-release-1", rig, hand_torque_nm=3.0)
    with pytest.raises(ExperimentError, match="mass_left_kg"):
        build_experiment("mass-release-1", rig, mass_left_kg=-1.0)
    with pytest.raises(ExperimentError, match="load_dofs"):
        build_experiment("mass-release-1", System("bare", ("a",), np.eye(1), np.zeros((1, 1)),
                                                  np.eye(1)))
