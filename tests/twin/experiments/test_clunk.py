"""The driving clunk event (paper 5.5-5.7): initial conditions, reference check, outcomes.

One run per variant, cached for the module (about 1 s each).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.experiments import clunk
from twin.experiments import clunk_outcome as co
from twin.model.modal import modal_analysis
from twin.powertrain import driving as drv
from twin.powertrain.reduced import rigid_body_mode

RELEASE_S = 4.5
MAIN_END_S = 4.67  # the paper's "minor impacts after 4.67 s"
MESHES = ("trans_mesh", "fd_mesh")


@pytest.fixture(scope="module")
def runs() -> dict[str, clunk.ClunkResult]:
    return {name: clunk.run(name) for name in clunk.VARIANTS}


def peak_speed(r: clunk.ClunkResult, element: str, t0: float, t1: float) -> float:
    v = [abs(i.rel_velocity_m_per_s) for i in r.sim.impacts
         if i.element == element and t0 <= i.t_s < t1]
    return max(v, default=0.0)


def test_initial_conditions_eq21_to_24() -> None:
    st = clunk.setup("baseline")
    s, ev = st.system, st.event
    psi = rigid_body_mode(s)
    j = np.diag(s.inertia_kgm2)
    i_eqv = float(np.sum(j * psi**2))
    assert st.equivalent_inertia_kgm2 == pytest.approx(i_eqv)
    t_eng = float(drv.engine_mean_torque_nm(220.0, 0.1, ev.engine))
    t_grad = 0.30 * 1500.0 * 9.81 * np.sin(0.2)
    acc = (t_eng - (t_grad + 30.0) / (1.47 * 3.45)) / i_eqv
    assert st.turbine_accel0_rad_per_s2 == pytest.approx(acc, rel=1e-12)
    # eq. 22: linear grounded sub-structure (meshes as plain springs), then eq. 23-24 offsets
    k = s.stiffness_nm_per_rad.copy()
    for c in s.clearances:
        g = c.gap_vector(s.n_dof)
        k += c.stiffness_n_per_m * np.outer(g, g)
    t_a = np.zeros(9)
    t_a[0] = t_eng
    theta_a = np.linalg.solve(k[:9, :9], -j[:9] * acc * psi[:9] + t_a)
    r3 = s.clearance("trans_mesh").coefficients_m[0]
    r6 = s.clearance("fd_mesh").coefficients_m[0]
    d3, d6 = 2.0e-3, 4.0e-3
    theta_a[:3] += d3 / (2 * r3) + 1.47 * d6 / (2 * r6)
    theta_a[3:6] += d6 / (2 * r6)
    np.testing.assert_allclose(st.theta0_rad[:9], theta_a, rtol=1e-9, atol=1e-12)
    assert st.theta0_rad[9] == 0.0
    np.testing.assert_allclose(st.omega0_rad_per_s, 220.0 * psi, rtol=1e-15)
    assert st.state0 == (1, 1)


def test_initial_state_accelerates_as_a_rigid_body() -> None:
    # With the eq. 22-24 start, every coordinate starts with the rigid-body acceleration.
    st = clunk.setup("baseline")
    s = st.system
    th, om = st.theta0_rad, st.omega0_rad_per_s
    torque = clunk.torque_function(st)(0.0, th, om)
    mean = drv.engine_mean_torque_nm(om[0], drv.throttle(0.0, st.event.throttle), st.event.engine)
    torque[0] -= float(drv.engine_pulsation_nm(th[0], st.event.pulsation, mean))  # mean only
    force = np.zeros(s.n_dof)
    for c in s.clearances:
        x = float(c.displacement_m(th))
        assert x > 0.5 * c.lash_m  # drive flank closed
        force += c.gap_vector(s.n_dof) * c.stiffness_n_per_m * (x - 0.5 * c.lash_m)
    rhs = torque - s.damping_nms_per_rad @ om - s.stiffness_nm_per_rad @ th - force
    acc = rhs / np.diag(s.inertia_kgm2)
    np.testing.assert_allclose(acc, st.turbine_accel0_rad_per_s2 * rigid_body_mode(s),
                               rtol=1e-6, atol=1e-6)


def test_held_inputs_match_continuous_radau(runs: dict[str, clunk.ClunkResult]) -> None:
    # Independent reference: Radau (rtol 1e-8, max step 0.1 ms) with the inputs evaluated
    # continuously, from the exact run's state at 4.49 s across the brake release.
    r = runs["baseline"]
    t0, span = 4.49, 0.045
    i = round(t0 / r.step_s)
    ref = clunk.reference_run(r.setup, t0, r.sim.theta_rad[:, i], r.sim.omega_rad_per_s[:, i],
                              span)
    ours = [e for e in r.sim.events if t0 <= e.t_s < t0 + span - 1e-3]
    theirs = [e for e in ref.events if e.t_s < span - 1e-3]
    assert len(ours) >= 6
    assert [(e.element, e.kind, e.side) for e in ours] == [
        (e.element, e.kind, e.side) for e in theirs]
    np.testing.assert_allclose([e.t_s for e in ours], [t0 + e.t_s for e in theirs],
                               rtol=0, atol=2e-5)
    n = ref.t_s.size
    np.testing.assert_allclose(r.sim.gaps_m[:, i:i + n], ref.gaps_m, rtol=0, atol=2e-6)


def test_relaxation_settled(runs: dict[str, clunk.ClunkResult]) -> None:
    for r in runs.values():
        assert r.change_nm < 1e-3
        assert r.sim.t_s[-1] == pytest.approx(8.0)


def test_brake_release_separates_both_meshes_single_sided(
    runs: dict[str, clunk.ClunkResult],
) -> None:
    r = runs["baseline"]
    for mesh in MESHES:
        assert r.separations_in(mesh, 0.0, RELEASE_S) == []
        assert r.impacts_in(mesh, 0.0, RELEASE_S) == []
        first = r.separations_in(mesh, RELEASE_S, 8.0)[0]
        assert RELEASE_S < first < RELEASE_S + 0.02  # right after the release
        main = [i for i in r.sim.impacts if i.element == mesh and RELEASE_S <= i.t_s < MAIN_END_S]
        assert len(main) >= 5
        assert {i.side for i in main} == {1}  # back onto the drive flank: single-sided
    assert all(i.side == 1 for i in r.sim.impacts)


def test_separation_cycles_near_axle_mode(runs: dict[str, clunk.ClunkResult]) -> None:
    r = runs["baseline"]
    axle = [m.frequency_hz for m in modal_analysis(r.setup.system, (1, 1)).modes
            if 25.0 < m.frequency_hz < 40.0]
    assert len(axle) == 2
    period = 1.0 / float(np.mean(axle))
    for mesh in MESHES:
        # a cycle: the rattle of re-contacts closer than a third of an axle period
        bursts = r.bursts(mesh, RELEASE_S, MAIN_END_S, gap_s=period / 3)
        assert 2 <= len(bursts) <= 4
        top = max(peak_speed(r, mesh, b[0], b[1] + 1e-9) for b in bursts)
        major = [b[0] for b in bursts if peak_speed(r, mesh, b[0], b[1] + 1e-9) > 0.3 * top]
        assert len(major) >= 2
        assert major[1] - major[0] == pytest.approx(period, rel=0.2)


@pytest.mark.parametrize("variant", ["low-damping", "constant-pulsation"])
def test_minor_impacts_after_4_67(runs: dict[str, clunk.ClunkResult], variant: str) -> None:
    # The paper's baseline has them; here only a weak shuffle damping or the paper's constant
    # pulsation amplitudes produce them (README).
    r = runs[variant]
    late = sum(len(r.impacts_in(m, MAIN_END_S, 4.8)) for m in MESHES)
    assert late >= 1
    for mesh in MESHES:
        assert peak_speed(r, mesh, MAIN_END_S, 4.8) < 0.3 * peak_speed(r, mesh, RELEASE_S,
                                                                        MAIN_END_S)
        assert r.impacts_in(mesh, 4.8, 8.0) == []  # the re-applied, held brake keeps them shut


def test_no_impacts_from_engine_transient_alone(runs: dict[str, clunk.ClunkResult]) -> None:
    # Throttle lift at 4.0-4.2 s without the brake: the shuffle response (8.2 %, decay time
    # 0.3 s) dies out with both meshes closed. (Later, coasting ever faster downhill with no
    # brake, the engine's drag reverses the load and the gears rattle; that is not the
    # transient.)
    r = runs["no-brake"]
    for mesh in MESHES:
        assert r.separations_in(mesh, 0.0, 6.0) == []
        assert r.impacts_in(mesh, 0.0, 6.0) == []


def test_low_first_mode_damping_more_late_impacts(runs: dict[str, clunk.ClunkResult]) -> None:
    base, low = runs["baseline"], runs["low-damping"]
    for mesh in MESHES:  # up to the late shuffle cycles much the same
        assert low.separations_in(mesh, RELEASE_S, 8.0)[0] == pytest.approx(
            base.separations_in(mesh, RELEASE_S, 8.0)[0], abs=1e-3)
        assert low.impacts_in(mesh, RELEASE_S, 8.0)[0] == pytest.approx(
            base.impacts_in(mesh, RELEASE_S, 8.0)[0], abs=1e-3)
    def late(r: clunk.ClunkResult) -> int:
        return sum(len(r.impacts_in(m, 4.65, 4.75)) for m in MESHES)

    assert late(low) >= 1.5 * late(base) + 2


@pytest.mark.parametrize("variant", ["pulsation-x2", "pulsation-x0.5"])
def test_pulsation_amplitude_no_significant_change(
    runs: dict[str, clunk.ClunkResult], variant: str
) -> None:
    base, r = runs["baseline"], runs[variant]
    for mesh in MESHES:
        assert r.separations_in(mesh, 0.0, RELEASE_S) == []
        assert r.separations_in(mesh, RELEASE_S, 8.0)[0] == pytest.approx(
            base.separations_in(mesh, RELEASE_S, 8.0)[0], abs=2e-3)
        assert r.impacts_in(mesh, RELEASE_S, 8.0)[0] == pytest.approx(
            base.impacts_in(mesh, RELEASE_S, 8.0)[0], abs=2e-3)
        assert peak_speed(r, mesh, RELEASE_S, MAIN_END_S) == pytest.approx(
            peak_speed(base, mesh, RELEASE_S, MAIN_END_S), rel=0.3)
        assert r.impacts_in(mesh, 4.8, 8.0) == []
        assert {i.side for i in r.sim.impacts} == {1}


def test_windows_do_not_change_the_result() -> None:
    # The same event relaxed over one 4.7 s window and over 0.1 s windows: the joins carry the
    # exact state and contact state on, so the impact lists agree.
    st = clunk.setup("baseline")
    short = clunk.run(st, duration_s=4.7)
    whole = clunk.run(st, duration_s=4.7, window_s=4.7, max_passes=30)
    a = [(e.element, e.kind, e.side) for e in short.sim.events]
    b = [(e.element, e.kind, e.side) for e in whole.sim.events]
    assert len(a) >= 20 and a == b
    np.testing.assert_allclose([e.t_s for e in short.sim.events],
                               [e.t_s for e in whole.sim.events], rtol=0, atol=1e-6)
    # both relaxations stop at 1e-3 N m; the angles (about 900 rad by then) agree to 1e-8
    np.testing.assert_allclose(short.sim.theta_rad, whole.sim.theta_rad, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(short.sim.gaps_m, whole.sim.gaps_m, rtol=0, atol=1e-7)
    assert short.sim.t_s.size == whole.sim.t_s.size == round(4.7 / short.step_s) + 1


def test_constant_pulsations_drive_the_late_impacts(runs: dict[str, clunk.ClunkResult]) -> None:
    # Why the amplitudes scale with the load: held constant, doubling them multiplies the late
    # impacts, against the paper; scaled, the doubled and halved runs match the baseline there.
    def late(r: clunk.ClunkResult) -> int:
        return sum(len(r.impacts_in(m, 4.65, 4.75)) for m in MESHES)

    for variant in ("pulsation-x2", "pulsation-x0.5"):
        assert abs(late(runs[variant]) - late(runs["baseline"])) <= 2
    assert late(runs["constant-pulsation"]) >= late(runs["baseline"]) + 1


def test_pulsations_scale_with_mean_engine_torque() -> None:
    p = drv.Pulsation()
    th = np.linspace(0.0, 10.0, 201)
    fixed = drv.engine_pulsation_nm(th, p)
    assert p.reference_torque_nm is not None
    at_ref = drv.engine_pulsation_nm(th, p, np.full_like(th, p.reference_torque_nm))
    np.testing.assert_allclose(at_ref, fixed, rtol=0, atol=1e-12)
    half = drv.engine_pulsation_nm(th, p, np.full_like(th, 0.5 * p.reference_torque_nm))
    np.testing.assert_allclose(half, 0.5 * fixed, rtol=0, atol=1e-12)
    motored = drv.engine_pulsation_nm(th, p, np.full_like(th, -30.0))
    np.testing.assert_allclose(motored, p.motored_fraction * fixed, rtol=0, atol=1e-12)


def _number(cell: str) -> float | None:
    try:
        return float(cell.split()[0])
    except (IndexError, ValueError):
        return None


def test_readme_figures_come_from_the_runs(runs: dict[str, clunk.ClunkResult]) -> None:
    # A rattle's count and a time to 0.01 ms can move with round-off on another CPU: a count by
    # one impact in ten, a time by 0.05 ms; more than that means the README is stale.
    text = (Path(__file__).resolve().parents[3] / "README.md").read_text()
    block = text.split(co.README_BEGIN)[1].split(co.README_END)[0]
    readme = co.parse_markdown(block)
    fresh = co.parse_markdown(co.markdown(co.outcome(runs)))
    assert list(readme) == list(fresh), "stale README: run python tools/readme_figures.py"
    for name, cells in fresh.items():
        for got, want in zip(readme[name], cells, strict=True):
            a, b = _number(got), _number(want)
            if a is None or b is None:
                assert got == want, (name, got, want)
            else:
                tol = 0.05 if "ms" in want else max(1.0, 0.1 * abs(b))
                assert abs(a - b) <= tol, (name, got, want)
