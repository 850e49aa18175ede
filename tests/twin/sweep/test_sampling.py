"""The sweep's fast path: coarse event grid with fine peak windows, and the equilibrium hint."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest

from twin.experiments.registry import build_experiment, build_experiment_hinted, static_equilibrium
from twin.model.system import System
from twin.powertrain.models import get_model
from twin.solvers import cache
from twin.solvers.exact.samples import sample_run
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import SimulationResult, result_from_raw, solve
from twin.sweep.apply import apply_scales
from twin.sweep.metrics import METRICS, MetricContext, pinion_acceleration
from twin.sweep.runner import ChunkTask, SweepConfig, columns, run_chunk
from twin.sweep.sampling import kernel_metrics, run_case
from twin.sweep.spec import Case

PEAK_DT_S = 2e-5
COARSE_DT_S = 0.01
EVENTS = ("impacts", "peak_closing_speed", "first_separation")
PEAKS = ("peak_twist", "peak_pinion_acceleration")
# (mass per side kg, lash scale, mean load N m): no clunk, the threshold region, a hard clunk
CASES = ((8.0, 1.0, 30.4), (15.0, 1.0, 30.4), (27.0, 1.4, 37.0))
CHANGES_RUN_S = 0.8  # the many-contact-changes case below: its whole clunk


def _metrics(r: SimulationResult, ctx: MetricContext) -> dict[str, np.ndarray]:
    return {n: np.array(METRICS[n].compute(r, ctx)) for n in (*EVENTS, *PEAKS)}


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]:g}kg-lash{c[1]:g}")
def runs(request: pytest.FixtureRequest) -> dict[str, Any]:
    m, lash, load = request.param
    system = apply_scales(get_model("rig"), {"lash_scale": lash})
    setup = build_experiment("mass-release-2", system, mass_left_kg=m, mass_right_kg=m,
                             mean_load_torque_nm=load, duration_s=1.0)
    ctx = MetricContext(system, setup.to_inputs())
    return {
        "ctx": ctx,
        "ref": solve(system, setup, dt_s=PEAK_DT_S),  # the fine-grid reference
        "other": solve(system, setup, dt_s=2.5e-4),  # another grid: round-off spread of events
        "fast": run_case(system, setup, 5e-4, COARSE_DT_S, ctx, PEAK_DT_S),
        "events_only": run_case(system, setup, 5e-4, COARSE_DT_S, ctx, PEAK_DT_S,
                                metrics=EVENTS),
        "kernel": kernel_metrics(system, setup, 5e-4, COARSE_DT_S, ctx, (*EVENTS, *PEAKS)),
    }


def _event_spread(a: SimulationResult, b: SimulationResult) -> float:
    assert [(e.element, e.kind) for e in a.events] == [(e.element, e.kind) for e in b.events]
    return max((abs(x.t_s - y.t_s) for x, y in zip(a.events, b.events, strict=True)),
               default=0.0)


def test_the_coarse_grid_finds_the_fine_grids_events(runs: dict[str, Any]) -> None:
    ref, fast = runs["ref"], runs["fast"]
    # Events do not depend on the grid except through where the root search starts (round-off,
    # amplified by grazing re-contacts): the coarse grid may differ from the reference by no more
    # than another fine grid does, with a margin of 10 and a floor of 1e-12 s.
    bound = 10 * _event_spread(ref, runs["other"]) + 1e-12
    assert _event_spread(ref, fast) <= bound
    assert _event_spread(ref, runs["events_only"]) <= bound
    want, got = _metrics(ref, runs["ctx"]), _metrics(fast, runs["ctx"])
    assert got["impacts"] == want["impacts"]
    np.testing.assert_array_equal(np.isnan(got["first_separation"]),
                                  np.isnan(want["first_separation"]))
    np.testing.assert_allclose(got["first_separation"], want["first_separation"], atol=bound,
                               rtol=0)
    # a closing speed moves by its impact's time shift times the relative acceleration; 1e-4
    # relative covers shifts up to ~1e-8 s at the rig's contact frequencies (~1e4 rad/s)
    np.testing.assert_allclose(got["peak_closing_speed"], want["peak_closing_speed"], rtol=1e-4)


def test_the_refined_peaks_are_the_fine_grids_peaks(runs: dict[str, Any]) -> None:
    want, got = _metrics(runs["ref"], runs["ctx"]), _metrics(runs["fast"], runs["ctx"])
    # The windows are samples of the same 20 us grid restarted from exact states: the twists
    # (smooth) agree to the restarts' round-off, the acceleration (contact spikes) to the
    # time shift of the impacts as above.
    np.testing.assert_allclose(got["peak_twist"], want["peak_twist"], rtol=1e-9)
    np.testing.assert_allclose(got["peak_pinion_acceleration"],
                               want["peak_pinion_acceleration"], rtol=1e-4)
    # the fast result holds far fewer samples than the reference
    assert runs["fast"].t_s.size < runs["ref"].t_s.size / 4


def test_event_metrics_alone_integrate_on_the_coarse_grid_only(runs: dict[str, Any]) -> None:
    r = runs["events_only"]
    assert np.allclose(np.diff(r.t_s), COARSE_DT_S)
    want, got = _metrics(runs["ref"], runs["ctx"]), _metrics(r, runs["ctx"])
    assert got["impacts"] == want["impacts"]


def _torques(system: System) -> list[np.ndarray]:
    load = system.load
    assert load is not None
    out = []
    for m in (0.0, 5.0, 20.0, 60.0):
        t = np.zeros(system.n_dof)
        t[list(load.dofs)] = load.torque_sign * (load.mean_load_torque_nm
                                                 + m * load.g_m_per_s2 * load.arm_length_m)
        out += [t, -t]
    return out


def test_a_hinted_equilibrium_is_the_full_searchs_for_every_hint() -> None:
    system = get_model("rig")
    for torque in _torques(system):
        theta, state = static_equilibrium(system, torque)
        for hint in itertools.product((1, -1, 0), repeat=len(system.clearances)):
            th, st = static_equilibrium(system, torque, hint=hint)
            assert st == state
            np.testing.assert_allclose(th, theta, rtol=1e-12, atol=1e-15)


def test_the_memoised_equilibrium_follows_a_changed_model() -> None:
    """The contact-state matrices are memoised per model: a stiffer model (K and the contact
    springs x2) after the base one must get its own: its equilibrium is the one solved here from
    scratch in the same contact state, not the base's."""
    base = get_model("rig")
    stiff = apply_scales(base, {"stiffness_scale": 2.0, "contact_stiffness_scale": 2.0})
    torque = _torques(base)[0]
    theta_b, state = static_equilibrium(base, torque)
    theta_s, state_s = static_equilibrium(stiff, torque, hint=state)
    assert state_s == state
    rhs = torque + stiff.contact_offset_torque(state)
    want = np.linalg.solve(stiff.contact_stiffness(state), rhs)
    np.testing.assert_allclose(theta_s, want, rtol=1e-10, atol=1e-15)
    assert not np.allclose(theta_s, theta_b, rtol=1e-3)


def test_a_hinted_build_is_the_plain_build() -> None:
    system = get_model("rig")
    plain = build_experiment("mass-release-2", system, mass_left_kg=12.0)
    hinted = build_experiment_hinted("mass-release-2", system, (0, 0), mass_left_kg=12.0)
    assert hinted.state0 == plain.state0
    np.testing.assert_allclose(hinted.theta0_rad, plain.theta0_rad, rtol=1e-12, atol=1e-15)


def test_a_kernel_only_run_samples_what_the_solver_samples() -> None:
    system = get_model("rig")
    setup = build_experiment("mass-release-2", system, duration_s=0.05)
    solver, _ = cache.cached_solver(system)
    inp = setup.to_inputs()
    assert inp.state0 is not None
    t = np.arange(0, 2501) * 2e-5
    args = (inp.theta0_rad, inp.omega0_rad_per_s, inp.state0, inp.schedule_t_s,
            inp.schedule_torque_nm)
    got = sample_run(solver, *args, t, 2e-5, 0.05)
    want = solver.run(*args, t, 0.05)
    assert got is not None
    np.testing.assert_array_equal(got[0], want.theta_rad)  # the same kernel call, bit for bit
    np.testing.assert_array_equal(got[1], want.omega_rad_per_s)


def test_the_kernel_modes_event_metrics_are_the_coarse_runs(runs: dict[str, Any]) -> None:
    got = runs["kernel"]
    assert got is not None
    # the same kernel call on the same coarse grid as run_case's: the same events, bit for bit
    want = _metrics(runs["fast"], runs["ctx"])
    for name in EVENTS:
        np.testing.assert_array_equal(np.array(got[name]), want[name])


def _curvature_gap(y: np.ndarray) -> float:
    """How far a grid's maximum of |y| may lie below the continuous one: max|y''| dt^2 / 8,
    y'' dt^2 read as the samples' second difference (x1.5: that underestimates it by at most
    (w dt)^2 / 12 at w dt <= 1)."""
    return 1.5 * float(np.abs(np.diff(y, 2)).max()) / 8.0


def test_the_kernel_modes_peaks_are_the_continuous_peaks(runs: dict[str, Any]) -> None:
    """The closed-form peaks are never below the fine grid's maxima (up to round-off, and for
    the acceleration spikes the impacts' time shifts bounded as above) and above them by at
    most the fine grid's curvature gap."""
    got, ref, ctx = runs["kernel"], runs["ref"], runs["ctx"]
    assert got is not None
    want = _metrics(ref, ctx)
    for k, ch in enumerate(ctx.system.channels):
        y = ref.channels[ch.name]
        assert got["peak_twist"][k] >= want["peak_twist"][k] * (1 - 1e-9)
        assert got["peak_twist"][k] <= want["peak_twist"][k] * (1 + 1e-9) + _curvature_gap(y)
    acc = pinion_acceleration(ref, ctx)
    assert acc is not None
    peak = want["peak_pinion_acceleration"][0]
    assert got["peak_pinion_acceleration"][0] >= peak * (1 - 1e-4)
    assert got["peak_pinion_acceleration"][0] <= peak * (1 + 1e-4) + _curvature_gap(acc)


def test_a_sweep_row_from_the_kernel_mode_has_the_windowed_rows_columns() -> None:
    cases = (Case(0, (("mass_kg", 15.0),)), Case(1, (("mass_kg", 27.0),)))
    fast_cfg = SweepConfig("mass-release-2")
    slow_cfg = SweepConfig("mass-release-2", kernel_peaks=False)
    assert columns(fast_cfg) == columns(slow_cfg)
    cols = columns(fast_cfg)
    for fast, slow in zip(run_chunk(ChunkTask(fast_cfg, cases)),
                          run_chunk(ChunkTask(slow_cfg, cases)), strict=True):
        assert fast.error == slow.error == ""
        got, want = dict(zip(cols, fast.metrics, strict=True)), dict(
            zip(cols, slow.metrics, strict=True))
        for name in ("impacts", "peak_closing_speed_m_per_s", "clunk", "first_separation_t_s",
                     "contact_energy_j"):
            np.testing.assert_array_equal(got[name], want[name])  # the same coarse-grid events
        # peaks: a 20 us grid's maxima lie below the continuous peak, by at most (w dt)^2 / 8
        # of it at the contact frequency w ~ 1e4 rad/s (0.5 %; x10 margin)
        for name in cols:
            if name.startswith("peak_") and name != "peak_closing_speed_m_per_s":
                assert got[name] >= want[name] * (1 - 1e-4)
                assert got[name] <= want[name] * 1.05


def test_the_kernel_modes_peaks_hold_over_many_contact_changes_against_the_numpy_loop(
) -> None:
    """A case of the bench's sweep (its case 154, cut to 0.8 s: all its ~250 contact changes)
    for which the former replay of the segments after the run read a pinion acceleration three
    times the true peak at t = 0.75 s: the peaks, now found from the run's own segment
    coefficients, against the independent numpy loop sampled densely inside every segment
    between its events (200 samples each)."""
    system = get_model("rig")
    m, load = 16.276639626149912, 29.089904769310312
    setup = build_experiment("mass-release-2", system, mass_left_kg=m, mass_right_kg=m,
                             mean_load_torque_nm=load, duration_s=CHANGES_RUN_S)
    inp = setup.to_inputs()
    ctx = MetricContext(system, inp)
    got = kernel_metrics(system, setup, 5e-4, COARSE_DT_S, ctx, PEAKS)
    assert got is not None
    ref = ExactSolver(system, backend="numpy")
    args = (inp.theta0_rad, inp.omega0_rad_per_s, inp.state0, inp.schedule_t_s,
            inp.schedule_torque_nm)
    events = ref.run(*args, np.array([0.0, CHANGES_RUN_S]), CHANGES_RUN_S).events
    edges = [0.0, *(e.t_s for e in events), CHANGES_RUN_S]
    segments = [np.linspace(a, b, 200) for a, b in itertools.pairwise(edges)]
    t = np.unique(np.concatenate(segments))
    dense = result_from_raw(system, "exact", t, ref.run(*args, t, CHANGES_RUN_S))
    acc = pinion_acceleration(dense, ctx)
    assert acc is not None
    outputs = [dense.channels[ch.name] for ch in system.channels] + [acc]
    peaks = [*got["peak_twist"], *got["peak_pinion_acceleration"]]
    for y, peak in zip(outputs, peaks, strict=True):
        # the curvature gap of each segment's uniform samples (as _curvature_gap), the largest
        gap = max(_curvature_gap(y[(t >= a) & (t <= b)]) for a, b in itertools.pairwise(edges)
                  if np.count_nonzero((t >= a) & (t <= b)) > 2)
        want = float(np.abs(y).max())
        assert peak >= want * (1 - 1e-6)
        assert peak <= want * (1 + 1e-6) + gap
