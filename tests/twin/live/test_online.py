"""OnlineTwin: chunked stepping equals one long exact run, release refinement, sensor offsets.

The references are independent of the chunking: :func:`twin.solvers.integrate.solve` over the whole
test in one call, and synthetic sample streams whose release instant and sensor law are known.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daq.codec import DecodedSample
from daq.mcapio import iter_events, iter_samples
from tests.twin._roundoff import impact_time_tol_s, restart_tol
from twin.analysis.testrun import TWIST_CHANNELS
from twin.experiments.registry import build_experiment
from twin.live.online import OnlineConfig, OnlineTwin, TwinChunk, concat, replay_online
from twin.live.worker import OnlineWorker
from twin.model.system import System
from twin.powertrain.models import get_model
from twin.solvers.integrate import solve

REC = Path(__file__).resolve().parents[3] / "recordings"
T0_NS = 1_800_000_000_000_000_000
STRAIN_T_NS = 500_000  # 2 kHz
GAINS = {"axle_left": 1200.0, "axle_right": 1200.0, "output_shaft": 5000.0}
SIGNAL = {"axle_left": "axle_left_mV", "axle_right": "axle_right_mV",
          "output_shaft": "output_shaft_mV"}


@pytest.fixture(scope="module")
def system() -> System:
    return get_model("rig")


def _row(system: System, ch: str) -> np.ndarray:
    c = system.channel("twist_" + ch)
    g = np.zeros(system.n_dof)
    for d, k in zip(c.dofs, c.coefficients, strict=True):
        g[d] += k
    return g


def _stream(system: System, *, release_ns: int, pre_s: float, post_s: float,
            masses: tuple[float, float] = (20.0, 20.0), arm_m: float = 0.6,
            offsets_mv: dict[str, float] | None = None, knock: bool = True,
            strain_from_model: bool = False, seed: int = 0) -> list[DecodedSample]:
    """STRAIN and ACCEL at 2 kHz on a grid from T0_NS, RIG_STATUS at 50 Hz; merged in time.

    Strain: the loaded twist before the release; after it the exact model's twist when
    ``strain_from_model`` (so the measurement *is* the model), else the loaded value. The bar
    accelerometers carry noise and, after the release, a decaying knock.
    """
    rng = np.random.default_rng(seed)
    offsets_mv = offsets_mv or {"axle_left": 0.4, "axle_right": -0.3, "output_shaft": 0.1}
    setup = build_experiment("mass-release-2", system, mass_left_kg=masses[0],
                             mass_right_kg=masses[1], arm_length_m=arm_m, duration_s=post_s)
    n = int((pre_s + post_s) / 5e-4)
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * STRAIN_T_NS
    t_s = np.asarray((t_ns - release_ns) * 1e-9, dtype=np.float64)
    after = t_s >= 0
    twist = {ch: np.full(n, float(_row(system, ch) @ setup.theta0_rad)) for ch in TWIST_CHANNELS}
    if strain_from_model:
        res = solve(system, setup, t_eval_s=t_s[after], duration_s=float(t_s[after][-1]))
        for ch in TWIST_CHANNELS:
            twist[ch][after] = res.channels["twist_" + ch]
    out = []
    for i in range(n):
        out.append(DecodedSample("STRAIN", int(t_ns[i]), int(t_ns[i]) + 80_000, i % 256, {
            SIGNAL[ch]: GAINS[ch] * twist[ch][i] + offsets_mv[ch] for ch in TWIST_CHANNELS}))
        a = rng.normal(0.0, 0.3, 3)
        if knock and t_s[i] > 0:
            a[:2] += 150.0 * np.exp(-t_s[i] / 1.5e-3)
        out.append(DecodedSample("ACCEL", int(t_ns[i]), int(t_ns[i]) + 90_000, i % 256, {
            "bar_left_m_per_s2": a[0], "bar_right_m_per_s2": a[1],
            "pinion_tangential_m_per_s2": a[2]}))
    for j, ts in enumerate(np.arange(T0_NS, t_ns[-1], 20_000_000)):
        held = float(ts < release_ns)
        out.append(DecodedSample("RIG_STATUS", int(ts), int(ts) + 100_000, j % 256, {
            "magnet_left": held, "magnet_right": held, "test_state": 2.0 - held,
            "mass_left_kg": masses[0], "mass_right_kg": masses[1], "test_id": 1.0,
            "arm_length_m": arm_m}))
    out.sort(key=lambda s: s.t_ns)
    return out


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("every", [1, 37, 700])
def test_chunked_stepping_equals_one_long_exact_run(system: System, every: int) -> None:
    release = T0_NS + 300 * STRAIN_T_NS + 250_000  # mid-interval: the onset refinement's estimate
    samples = _stream(system, release_ns=release, pre_s=0.3, post_s=1.5)
    twin = OnlineTwin(system, config=OnlineConfig(duration_s=1.5))
    chunks = twin.process(samples, every=every)
    run = concat(chunks)
    assert twin.tests and twin.tests[0].t_ns == release
    m = run.simulated
    t_s = np.asarray((run.t_ns[m] - release) * 1e-9, dtype=np.float64)
    setup = build_experiment("mass-release-2", system, mass_left_kg=20.0, mass_right_kg=20.0,
                             arm_length_m=0.6, duration_s=float(t_s[-1]))
    ref = solve(system, setup, solver="exact", t_eval_s=t_s)
    # Each restart (one per chunk) maps the state into modal coordinates and back; the impacts
    # amplify that round-off, so the bound follows from the restart count and the amplification.
    restarts = len(chunks)
    quiet = t_s < 0.45  # before the first impact
    tol_quiet = restart_tol(system, 0.45, restarts)
    tol = restart_tol(system, float(t_s[-1]), restarts)
    ref0 = solve(system, build_experiment(
        "mass-release-2", system, mass_left_kg=20.0, mass_right_kg=20.0, arm_length_m=0.6,
        duration_s=0.45), t_eval_s=t_s[quiet], duration_s=0.45)
    assert tol_quiet < 1e-7  # the bounds still test something
    for ch in TWIST_CHANNELS:
        assert _rel(run.simulated_rad[ch][m][quiet], ref0.channels["twist_" + ch]) < tol_quiet
    for ch in TWIST_CHANNELS:
        assert _rel(run.simulated_rad[ch][m], ref.channels["twist_" + ch]) < tol, ch
    for i, c in enumerate(ref.clearance_names):
        assert _rel(run.gaps_m[c][m], ref.gaps_m[i]) < tol, c
    # the same impacts (a clunk: both clearances cross), at the same instants
    assert len(ref.impacts) > 4
    assert {i.element for i in ref.impacts} == {"parking_pawl", "final_drive"}
    assert [(i.element, i.side) for i in run.impacts] == [(i.element, i.side)
                                                         for i in ref.impacts]
    gap_scale = {c: float(np.max(np.abs(ref.gaps_m[i])))
                 for i, c in enumerate(ref.clearance_names)}
    for got, want in zip(run.impacts, ref.impacts, strict=True):
        err_s = abs((got.t_ns - release) * 1e-9 - want.t_s)
        assert err_s < impact_time_tol_s(tol, gap_scale[want.element],
                                          want.rel_velocity_m_per_s), (want, err_s)


def test_model_generated_strain_is_reproduced_exactly(system: System) -> None:
    """Strain made by gain x model twist + offset: measured rad equals simulated rad, so the
    release time, the offsets (pre-release mean vs loaded twist) and the gains line up.

    Light masses keep the lashes closed: with a long rattle, restart rounding is amplified from
    impact to impact (vibro-impact motion is that sensitive) and would hide what is checked."""
    release = T0_NS + 400 * STRAIN_T_NS + 250_000
    samples = _stream(system, release_ns=release, pre_s=0.3, post_s=0.8,
                      strain_from_model=True, masses=(8.0, 9.0), arm_m=0.55)
    twin = OnlineTwin(system, config=OnlineConfig(duration_s=1.0))
    run = concat(twin.process(samples, every=50))
    info = twin.tests[0]
    assert (info.mass_left_kg, info.mass_right_kg, info.arm_length_m) == (8.0, 9.0, 0.55)
    assert info.load_source == "status"
    assert info.calibration["axle_left"]["offset_mv"] == pytest.approx(0.4, abs=1e-9)
    assert info.calibration["output_shaft"]["offset_mv"] == pytest.approx(0.1, abs=1e-9)
    m = run.simulated
    assert m.sum() == sum(1 for s in samples if s.message == "STRAIN" and s.t_ns >= release)
    for ch in TWIST_CHANNELS:
        meas, sim = run.measured_rad[ch][m], run.simulated_rad[ch][m]
        assert np.max(np.abs(meas - sim)) < 1e-9 * np.max(np.abs(sim)), ch
        assert np.ptp(sim) > 1e-4  # the test moves: the comparison means something
    assert np.all(np.isnan(run.simulated_rad["axle_left"][~m]))


@pytest.mark.parametrize("threshold", [50.0, 1e6])
def test_release_refined_from_the_accelerometer_onset(system: System, threshold: float) -> None:
    """True release between two 2 kHz samples, status edge up to 20 ms late; with a huge accel
    threshold only the late magnet edge fires, and the onset search still finds the knock."""
    release = T0_NS + 1000 * STRAIN_T_NS + 70_000_000 % 20_000_000 + 123_457
    samples = _stream(system, release_ns=release, pre_s=0.6, post_s=0.2, seed=3)
    twin = OnlineTwin(system, config=OnlineConfig(duration_s=0.2,
                                                  accel_threshold_m_per_s2=threshold))
    twin.process(samples, every=20)
    info = twin.tests[0]
    assert info.refined_by == "accel onset"
    assert info.source == ("accel" if threshold < 1e3 else "release")
    if info.source == "release":
        assert info.candidate_t_ns - release > 1_000_000  # the status edge alone was late
    assert abs(info.t_ns - release) <= STRAIN_T_NS // 2


def test_no_onset_falls_back_to_the_candidate(system: System) -> None:
    release = T0_NS + 1000 * STRAIN_T_NS
    samples = _stream(system, release_ns=release, pre_s=0.6, post_s=0.1, knock=False)
    twin = OnlineTwin(system, config=OnlineConfig(duration_s=0.1))
    twin.process(samples)
    info = twin.tests[0]
    assert info.refined_by == "candidate" and info.source == "release"
    assert 0 <= info.candidate_t_ns - release < 20_000_000


@pytest.mark.parametrize("name", ["mass-release-1", "mass-release-2"])
def test_replay_of_a_sample_recording(name: str) -> None:
    path = REC / f"{name}.mcap"
    twin = OnlineTwin(config=OnlineConfig(duration_s=10.0))
    run = replay_online(path, twin)
    trigger = next(e.t_ns for e in iter_events(path) if e.kind == "trigger")
    strain_t = np.array([s.t_ns for s in iter_samples(path, ["STRAIN"])])
    assert np.array_equal(run.t_ns, strain_t)
    # every sample after the trigger has a simulated partner, none before the release
    assert run.simulated[strain_t > trigger].all()
    rel = twin.tests[0].t_ns
    assert not run.simulated[strain_t < rel].any()
    # the emulator releases on a status tick, so the edge is on time: onset within a sample
    assert abs(rel - trigger) <= STRAIN_T_NS
    crossed = {i.element for i in run.impacts}
    assert crossed == (set() if name == "mass-release-1" else {"parking_pawl", "final_drive"})
    m = run.simulated
    for ch in TWIST_CHANNELS:  # measured and simulated tell the same story: the released step
        meas, sim = run.measured_rad[ch][m], run.simulated_rad[ch][m]
        step_meas = np.mean(meas[-200:]) - meas[0]
        step_sim = np.mean(sim[-200:]) - sim[0]
        assert step_meas == pytest.approx(step_sim, rel=0.15), ch


@pytest.mark.parametrize("name", ["mass-release-1", "mass-release-2", "rocking"])
def test_release_matches_the_replay_of_the_whole_recording(name: str) -> None:
    """Live and replay start the model at the same instant (twin.analysis.measured, from the
    file)."""
    measured = pytest.importorskip("twin.analysis.measured")
    path = REC / f"{name}.mcap"
    twin = OnlineTwin(config=OnlineConfig(duration_s=0.2))
    replay_online(path, twin)
    assert [t.t_ns for t in twin.tests] == [measured.load_measured(path).release_t_ns]


def test_live_rocking_fits_the_hands_as_the_replay_does(identified: Path) -> None:
    """Experiment III live: the hand torque is fitted on the history at the hands-off and the
    model is run through the rocking, so the free response starts from the rocked state. The
    reference is the replay of the whole recording (same fit, offsets from the end rest). The
    twin is the rig's own, identified from its experiment I: the shipped values have one low
    mode where this rig has two (1.41, 1.46 Hz), and no start follows it (0.13-0.17 over 1 s
    from the hands, against 0.05 identified)."""
    from twin.analysis.measured import load_measured
    from twin.analysis.replay import run_against_twin

    path = REC / "rocking.mcap"
    twin = OnlineTwin(get_model("rig", identified),
                      config=OnlineConfig(experiment="rocking", duration_s=2.0))
    live = replay_online(path, twin)
    assert twin.errors == []
    offline = run_against_twin(load_measured(path), params_path=identified)
    fit, ref = twin.tests[0].rocking, offline.setup["rocking"]
    assert fit is not None and fit["rock_cycles"] == ref["rock_cycles"] == 3  # the emulator's
    assert fit["rock_frequency_hz"] == pytest.approx(1.2, rel=0.02)
    assert fit["hand_torque_nm"] == pytest.approx(ref["hand_torque_nm"], rel=0.01)
    rel = twin.tests[0].t_ns
    m = live.simulated & (live.t_ns <= rel + 1_000_000_000)
    idx = np.searchsorted(offline.t_ns, live.t_ns[m])
    assert np.array_equal(offline.t_ns[idx], live.t_ns[m])
    # the live twin follows the replay's simulation: their motion onsets differ by a sample,
    # which the output shaft, crossing the pawl lash, shows most
    follow = {"axle_left": 0.01, "axle_right": 0.01, "output_shaft": 0.05}
    for ch in TWIST_CHANNELS:
        meas, sim = live.measured_rad[ch][m], live.simulated_rad[ch][m]
        p2p = float(np.ptp(meas))
        assert np.sqrt(np.mean((sim - offline.simulated_rad[ch][idx]) ** 2)) < follow[ch] * p2p
        # ... and the measurement: a start from rest under the load would be off by ~0.3
        assert np.sqrt(np.mean((sim - meas) ** 2)) < 0.07 * p2p, ch
    # the hands-on phase, simulated back in time at the hands-off, is the replay's too
    bf = live.backfill
    assert bf is not None and bf.size > 1000
    shift_ns = 1e9 * fit["rock_cycles"] / fit["rock_frequency_hz"]
    assert abs(int(bf.t_ns[0]) - (rel - shift_ns)) <= STRAIN_T_NS and bf.t_ns[-1] < rel
    idx = np.searchsorted(offline.t_ns, bf.t_ns)
    assert np.array_equal(offline.t_ns[idx], bf.t_ns)
    for ch in TWIST_CHANNELS:
        p2p = float(np.ptp(bf.measured_rad[ch]))
        sim = bf.simulated_rad[ch]
        assert np.sqrt(np.mean((sim - offline.simulated_rad[ch][idx]) ** 2)) < follow[ch] * p2p
        assert np.sqrt(np.mean((sim - bf.measured_rad[ch]) ** 2)) < 0.15 * p2p, ch
    assert {i.side for i in bf.impacts} == {-1, 1}  # rocked through both flanks


@pytest.mark.parametrize("name", ["mass-release-1", "mass-release-2", "rocking"])
def test_auto_picks_the_experiment_from_the_rig_status(name: str) -> None:
    """experiment="auto" (the live default) runs what RIG_STATUS reports: the same simulation
    as the experiment named explicitly."""
    path = REC / f"{name}.mcap"
    auto = OnlineTwin(config=OnlineConfig(experiment="auto", duration_s=0.5))
    run_auto = replay_online(path, auto)
    named = OnlineTwin(config=OnlineConfig(experiment=name, duration_s=0.5))
    run_named = replay_online(path, named)
    assert auto.errors == [] and [t.experiment for t in auto.tests] == [name]
    assert (auto.tests[0].rocking is not None) == (name == "rocking")
    assert np.array_equal(run_auto.simulated, run_named.simulated)
    for ch in TWIST_CHANNELS:
        np.testing.assert_array_equal(run_auto.simulated_rad[ch], run_named.simulated_rad[ch])


def test_live_rocking_needs_rest_before_the_hands_go_on() -> None:
    path = REC / "rocking.mcap"
    samples = list(iter_samples(path, ["STRAIN", "ACCEL", "RIG_STATUS"]))
    start = samples[0].t_ns + 1_000_000_000  # joined mid-rocking
    twin = OnlineTwin(config=OnlineConfig(experiment="rocking", duration_s=0.5))
    run = concat(twin.process(s for s in samples if s.t_ns >= start))
    assert twin.tests == [] and not run.simulated.any()
    assert len(twin.errors) == 1 and "rest" in twin.errors[0] and "skipped" in twin.errors[0]


def _worker_reference(system: System) -> tuple[list[DecodedSample], list[TwinChunk]]:
    """A 20 kg release streamed for 0.8 s, and one offline pass over it (the reference)."""
    release = T0_NS + 300 * STRAIN_T_NS + 250_000
    samples = _stream(system, release_ns=release, pre_s=0.3, post_s=0.5)
    return samples, OnlineTwin(system, config=OnlineConfig(duration_s=0.6)).process(samples)


def test_worker_thread_gives_the_same_simulation(system: System) -> None:
    samples, ref_chunks = _worker_reference(system)
    ref = concat(ref_chunks)
    got: list[TwinChunk] = []
    with OnlineWorker(OnlineTwin(system, config=OnlineConfig(duration_s=0.6)), got.append,
                      interval_s=0.002, clock_ns=lambda: T0_NS + 10**10) as worker:
        for s in samples:
            worker.put(s)
    lag = worker.close()
    run = concat(got)
    assert not worker.errors
    assert np.array_equal(run.t_ns, ref.t_ns) and np.array_equal(run.simulated, ref.simulated)
    m = ref.simulated
    tol = restart_tol(system, 0.6, len(ref_chunks) + len(got))  # other chunks: other restarts
    for ch in TWIST_CHANNELS:
        assert _rel(run.simulated_rad[ch][m], ref.simulated_rad[ch][m]) < tol
    assert lag.samples == int(m.sum())
    # the fixed clock: lag = clock - receive stamp, exactly
    expect = (T0_NS + 10**10 - ref.rx_t_ns[m]) * 1e-6
    assert lag.max_ms == pytest.approx(expect.max()) and lag.p50_ms == pytest.approx(
        np.percentile(expect, 50))


def test_worker_run_on_the_callers_thread_gives_the_same_simulation(system: System) -> None:
    """run_batch (the twin's child process: one thread) equals one offline pass."""
    samples, ref_chunks = _worker_reference(system)
    ref = concat(ref_chunks)
    got: list[TwinChunk] = []
    worker = OnlineWorker(OnlineTwin(system, config=OnlineConfig(duration_s=0.6)), got.append,
                          clock_ns=lambda: T0_NS + 10**10)
    for a in range(0, len(samples), 37):
        worker.run_batch(samples[a:a + 37])
    lag = worker.close()
    assert worker.close() == lag  # safe twice
    run = concat(got)
    assert not worker.errors
    assert np.array_equal(run.t_ns, ref.t_ns) and np.array_equal(run.simulated, ref.simulated)
    m = ref.simulated
    tol = restart_tol(system, 0.6, len(ref_chunks) + len(got))
    for ch in TWIST_CHANNELS:
        assert _rel(run.simulated_rad[ch][m], ref.simulated_rad[ch][m]) < tol
    assert lag.samples == int(m.sum()) and lag.steps >= len(samples) // 37


def test_bad_config_is_named() -> None:
    from twin.errors import ExperimentError

    with pytest.raises(ExperimentError, match="time_scale"):
        OnlineConfig(time_scale=0.0)
