"""Run the twin against a recorded test: :func:`run_against_twin` -> :class:`TestRun`.

Steps: build the model (``twin.powertrain.models.MODELS``), the registered experiment of the
recording with the recorded masses and load arm, simulate at the measured STRAIN (and ACCEL) sample
times after the release, turn the bridge mV into twist with a sensor map (by default calibrated on
the recording, :mod:`twin.analysis.calibration`), and compare (:mod:`twin.analysis.metrics`).

Time alignment. Model time 0 is the refined release of the recording
(:attr:`MeasuredTest.release_t_ns`); a sample at ``t_ns`` is simulated at
``t_s = (t_ns - release_t_ns) / 1e9``, and simulated arrays are NaN before the release.

Rocking (experiment III). The twin's ``rocking`` experiment starts at rest under the mean load,
rocks the hubs with an alternating (square-wave) hand torque for ``rock_cycles`` cycles at
``rock_frequency_hz`` and then lets go. In the recording (emulated or real) only the hands-off
instant is marked (the recorder's "release"); the hand torque is not measured. So:

* the twin's hands-off is put on the recorded release: model time ``D = rock_cycles /
  rock_frequency_hz`` is recorded time 0, and the simulation is shown from ``-D`` on;
* hands-on is where the measured axle twist first leaves its rest level (1 % of the largest
  excursion, :data:`twin.analysis.onset.ONSET_FRACTION`), the number of cycles is the whole
  number of periods of the dominant frequency (a least-squares periodogram) in that span
  before the release, and the frequency is cycles over that span (counting big humps missed
  the small first one of a rocking whose amplitude grows, and clipped peaks);
* a hand does not push in square waves: the schedule is replaced by a sine of the same
  fundamental (``4/pi`` of the square wave's amplitude), held piecewise constant over
  :data:`SINE_STEPS` steps per cycle as the exact solver requires (:data:`HAND_PROFILE`);
* the amplitude is bisected (in log, :data:`ROCK_FIT_ITERATIONS` steps) until the simulated
  left-axle peak-to-peak over the last rocking cycle equals the measured one (the response
  jumps once the far flank is reached, so a proportional update does not converge).

The estimates and the fitted torque are in ``TestRun.setup["rocking"]``; the NRMSE windows
still start at the release. A rocking test recorded from the hands-off on (no rest and no
rocking before it) starts instead from the state fitted to its free response
(:func:`free_rocking_setup`, ``setup["rocking"]["start"] == "free response"``, model time 0 at
the release).

Clipped samples (a gauge at the end of its DBC raw range,
:meth:`twin.analysis.measured.SignalBlock.clipped`) are NaN for the calibration, the fits and
the NRMSE (``TestRun.measured_rad`` keeps them as recorded); ``setup["clipped_samples"]`` counts
them per channel.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.analysis.calibration import (
    SensorMap,
    calibrate_at_rest,
    calibrate_from_load_step,
    calibrate_with_gauges,
    nominal_sensor_map,
)
from twin.analysis.freestate import fit_free_state, rocked_start, rocking_scale_nm
from twin.analysis.measured import ACCEL_MESSAGE, STRAIN_MESSAGE, MeasuredTest, describe
from twin.analysis.metrics import compare
from twin.analysis.onset import motion_onset
from twin.analysis.rigfile import GaugeCalibration
from twin.analysis.testrun import ACCEL_SIGNALS, TWIST_CHANNELS, MarkedEvent, SimImpact, TestRun
from twin.errors import ExperimentError
from twin.experiments.registry import ExperimentSetup, build_experiment, static_equilibrium
from twin.model.modal import contact_damping, modal_analysis
from twin.model.system import System
from twin.powertrain.models import get_model
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import SimulationResult, solve

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ROCK_REST_MIN_S = 0.1  # rest needed before the hands go on (as the online twin)
ROCK_FIT_ITERATIONS = 16  # bisection steps for the hand torque (0.02 % of the bracket)
HAND_PROFILE = "sine"
SINE_STEPS = 40
#: a process replaying at most this many tests runs the exact solver's numpy loop for the
#: experiments solved once: loading the compiled kernel (about 0.8 s CPU and 70 MB per process)
#: costs more than it saves on a few 10 s runs (0.2 s each in numpy, 0.02 s compiled). A
#: rocking test solves 17 times (the hand-torque fit) and keeps the kernel.
NUMPY_LOOP_MAX_TESTS = 3


def pick_exact_backend(experiment: str, tests_in_process: int) -> str:
    """The exact solver backend for one of ``tests_in_process`` replays (see
    :data:`NUMPY_LOOP_MAX_TESTS`); the two agree to rounding, so this is speed only."""
    few = tests_in_process <= NUMPY_LOOP_MAX_TESTS
    return "numpy" if few and experiment != "rocking" else "auto"


def _overrides(measured: MeasuredTest) -> dict[str, Any]:
    over: dict[str, Any] = {}
    ml, mr = measured.masses_kg
    if math.isfinite(ml):
        over["mass_left_kg"] = ml
    if math.isfinite(mr):
        over["mass_right_kg"] = mr
    if math.isfinite(measured.arm_length_m) and measured.arm_length_m > 0:
        over["arm_length_m"] = measured.arm_length_m
    return over


def _calibrate(measured: MeasuredTest, system: System, setup: ExperimentSetup,
               gauges: dict[str, GaugeCalibration] | None = None) -> SensorMap:
    """A rig file's known gauge calibration where it has one; else the load step (released
    tests) or nominal gains with rest offsets (rocking)."""
    released = not np.allclose(setup.torque_before_nm, setup.torque_after_nm)
    if gauges and len(gauges) == len(TWIST_CHANNELS):
        fallback = nominal_sensor_map()  # nothing of it is used but the accelerometers
    elif released:
        fallback = calibrate_from_load_step(measured, system, setup)
    else:
        fallback = calibrate_at_rest(measured, system, setup)
    return calibrate_with_gauges(measured, system, setup, gauges, fallback) if gauges \
        else fallback


def _twists(measured: MeasuredTest, smap: SensorMap) -> tuple[dict[str, FloatArray],
                                                              dict[str, FloatArray]]:
    block = measured.block(STRAIN_MESSAGE)
    mv = {ch: block.signal(smap.calibration(ch).signal) for ch in TWIST_CHANNELS}
    rad = {ch: smap.to_rad(ch, v) for ch, v in mv.items()}
    return mv, rad


def clipped_masks(measured: MeasuredTest, smap: SensorMap) -> dict[str, NDArray[np.bool_]]:
    """Channel -> (n,) True where the gauge's STRAIN sample is clipped (at its DBC raw range's
    end): left out of calibration, fits and NRMSE, counted in ``setup["clipped_samples"]``."""
    block = measured.block(STRAIN_MESSAGE)
    return {ch: block.clipped(smap.calibration(ch).signal) for ch in TWIST_CHANNELS}


def _masked(rad: dict[str, FloatArray], clip: dict[str, NDArray[np.bool_]]
            ) -> dict[str, FloatArray]:
    return {ch: np.where(clip[ch], np.nan, v) if clip[ch].any() else v for ch, v in rad.items()}


# -- rocking alignment ------------------------------------------------------------------------

ROCK_BAND_HZ = (0.3, 5.0)


def _dominant_hz(t_s: FloatArray, x: FloatArray) -> float:
    """Frequency of the sinusoid (plus constant) that best fits x, searched over ROCK_BAND_HZ.

    A least-squares periodogram on a fine grid: robust to the flat lash stretches and the
    axle-mode ripple that would fool extremum or zero-crossing counts. Shapes (n,).
    """
    grid = np.arange(ROCK_BAND_HZ[0], ROCK_BAND_HZ[1], 0.002)
    xc = x - x.mean()
    best, best_hz = -1.0, float(grid[0])
    for f in grid:
        w = 2 * np.pi * f * t_s
        basis = np.column_stack((np.sin(w), np.cos(w), np.ones_like(w)))
        coef, *_ = np.linalg.lstsq(basis, xc, rcond=None)
        explained = float(np.sum((basis @ coef) ** 2))
        if explained > best:
            best, best_hz = explained, float(f)
    return best_hz


def rocking_setup(source: str, system: System, over: dict[str, Any], t_s: FloatArray,
                  axle_rad: FloatArray, rest_rad: float, t_end: float,
                  exact_solver: ExactSolver | None = None
                  ) -> tuple[ExperimentSetup, dict[str, Any]]:
    """The twin's rocking experiment aligned on a test's left-axle twist (see module doc).

    ``t_s`` (n,) is time from the hands-off, ``axle_rad`` (n,) the measured left-axle twist and
    ``rest_rad`` the model's left-axle twist at rest under the mean load; ``source`` names the
    test in errors. Returns the setup (model time 0 is hands-on) and the fit's estimates.
    """
    ok = np.isfinite(axle_rad)  # clipped samples are NaN: the fit leaves them out
    t_all = t_s
    t_s, axle_rad = t_s[ok], axle_rad[ok]
    pre = t_s < 0
    if pre.sum() < 200:
        raise ExperimentError(f"{source}: rocking needs at least 0.1 s of recording "
                              "before the hands let go")
    tp, xp = t_s[pre], axle_rad[pre] - rest_rad
    # onset: leaving the level the record starts at (the rest, whatever the gauge offsets)
    k = motion_onset(xp, tp < tp[0] + ROCK_REST_MIN_S)
    t_on = float(tp[k]) if k is not None else float(tp[0])
    if t_on - float(tp[0]) < ROCK_REST_MIN_S:
        raise ExperimentError(
            f"{source}: the record starts {t_on - float(tp[0]):.3f} s before the driveline "
            f"moves; the hand fit needs the whole rocking and {ROCK_REST_MIN_S:g} s of rest "
            "before it (record rocking tests with a longer pre-trigger time, e.g. "
            "'rigtwin record --experiment rocking', whose default is 6 s)")
    # whole cycles of the dominant frequency between onset and release: counting big humps
    # misses the first, small one of a rocking whose amplitude grows (and clipped peaks)
    f_dom = _dominant_hz(tp[tp >= t_on], xp[tp >= t_on])
    cycles = max(1, round(-t_on * f_dom))
    f = cycles / -t_on  # the hands act from the onset of motion to the release
    duration = cycles / f
    last = (tp >= -1.0 / f)
    p2p_meas = float(np.ptp(xp[last]))
    hand = float(over.pop("hand_torque_nm", 0.0)) or None
    base = dict(over, rock_cycles=cycles, rock_frequency_hz=f)
    total = duration + max(t_end, 1e-3)

    def make(amp: float, dur: float) -> ExperimentSetup:
        s = build_experiment("rocking", system, **base, hand_torque_nm=amp, duration_s=dur)
        return _sine_hands(s, system, f, cycles) if HAND_PROFILE == "sine" else s

    fitted = hand is None
    if hand is None:
        ch = system.channel("twist_axle_left")
        tt = np.linspace(duration - 1.0 / f, duration, 400)
        if not ok[(t_all >= -1.0 / f) & (t_all < 0)].all():
            # clipped peaks: the model is read where the gauge was not clipped
            tt = np.unique(tp[last] + duration)
        exact = exact_solver if exact_solver is not None else ExactSolver(system)

        def p2p(amp: float) -> float:
            # the raw exact run: only theta is needed, not a full SimulationResult
            s = make(amp, duration)
            raw = exact.run(s.theta0_rad, s.omega0_rad_per_s, s.state0, s.schedule_t_s,
                            s.schedule_torque_nm, tt, duration)
            return float(np.ptp(ch.evaluate(raw.theta_rad)))

        # the response jumps once the far flank is reached, so bisect (in log) rather than
        # scale: the last-cycle peak-to-peak grows monotonically with the hand torque
        t_m = max(rocking_scale_nm(system), 1.0)
        lo, hi = math.log(0.05 * t_m), math.log(30.0 * t_m)
        for _ in range(ROCK_FIT_ITERATIONS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if p2p(math.exp(mid)) < p2p_meas else (lo, mid)
        hand = math.exp(0.5 * (lo + hi))
    info = {"rock_cycles": cycles, "rock_frequency_hz": f, "hand_torque_nm": hand,
            "hand_torque_fitted": fitted, "hand_profile": HAND_PROFILE,
            "hand_sine_amplitude_nm": (4.0 / math.pi) * hand if HAND_PROFILE == "sine" else None,
            "hands_on_t_s": -duration, "motion_onset_t_s": t_on,
            "last_cycle_p2p_axle_left_rad": p2p_meas,
            "alignment": "twin hands-off on the recorded release", "start": "hands"}
    return make(hand, total), info


def free_rocking_setup(source: str, system: System, rest: ExperimentSetup, t_s: FloatArray,
                       rad: dict[str, FloatArray], t_end: float, exact_backend: str = "auto"
                       ) -> tuple[ExperimentSetup, dict[str, Any]]:
    """A rocking test from its hands-off on: the state there fitted to the measured free
    response (:func:`twin.analysis.freestate.fit_free_state`, once from the rest under the mean
    load and once from a simulated rocking's state, :func:`~twin.analysis.freestate.rocked_start`;
    the better fit over its window is kept), then the mean load alone. Model time 0 is the
    hands-off; ``rad`` holds NaN at clipped samples, which the fit leaves out;
    ``exact_backend`` as :func:`run_against_twin`."""
    solver = ExactSolver(system, exact_backend)
    n = system.n_dof
    rows = {ch: system.channel("twist_" + ch).evaluate(np.eye(n)) for ch in TWIST_CHANNELS}
    theta_rest, _ = static_equilibrium(system, rest.torque_after_nm)
    valid = {ch: np.isfinite(v) for ch, v in rad.items()}
    q = rest.torque_after_nm
    th_r, om_r, picked = rocked_start(system, solver, q, rows, t_s, rad)
    fits = [(fit_free_state(system, solver, q, rows, t_s, rad, valid, th0, om0, source=source),
             what) for th0, om0, what in ((theta_rest, np.zeros(n), "rest"),
                                          (th_r, om_r, "rocked"))]
    fs, start = min(fits, key=lambda f: sum(v ** 2 for v in f[0].nrmse.values()))
    setup = replace(rest, name="rocking", torque_before_nm=q, theta0_rad=fs.theta_rad,
                    omega0_rad_per_s=fs.omega_rad_per_s, state0=fs.state,
                    duration_s=max(t_end, 1e-3), schedule_t_s=np.zeros(1),
                    schedule_torque_nm=q[None, :].copy())
    info = {"start": "free response", "free_window_s": fs.window_s,
            "free_window_nrmse": fs.nrmse, "free_modes_hz": list(fs.modes_hz),
            "free_solves": sum(f.solves for f, _ in fits) + int(picked["runs"]),
            "free_fit_from": start if start == "rest" else (
                f"a rocking's state (hands {picked['hand_x_mean_load']:.2g} x the mean load, "
                f"{abs(picked['offset_s']):.2f} s before its hands-off)"),
            "alignment": "twin state fitted at the recorded release (hands-off)"}
    return setup, info


def _sine_hands(setup: ExperimentSetup, system: System, f: float,
                cycles: int) -> ExperimentSetup:
    """The rocking setup with its square-wave hand torque replaced by a sine of the same
    fundamental amplitude (pi/4 of the square wave's), held piecewise constant over
    :data:`SINE_STEPS` steps per cycle (the exact solver takes piecewise-constant torques)."""
    rest = setup.torque_after_nm
    push = setup.schedule_torque_nm[0] - rest  # first half cycle pushes along the load
    n = SINE_STEPS * cycles
    t0 = np.arange(n) / (SINE_STEPS * f)
    mid = (np.arange(n) + 0.5) / (SINE_STEPS * f)
    rows = rest + (4.0 / np.pi) * np.sin(2 * np.pi * f * mid)[:, None] * push
    return replace(setup, schedule_t_s=np.r_[t0, cycles / f],
                   schedule_torque_nm=np.vstack((rows, rest)))


# -- simulated accelerometers -----------------------------------------------------------------


def angular_acceleration(system: System, setup: ExperimentSetup, result: SimulationResult,
                         idx: NDArray[np.int64]) -> FloatArray:
    """theta'' (n_dof, m) at result samples ``idx`` from the equations of motion of the
    contact state in force at each sample (exact for the piecewise-linear model)."""
    minv = np.linalg.inv(system.inertia_kgm2)
    t = result.t_s[idx]
    k_state = np.searchsorted(result.state_t_s, t, side="right") - 1
    k_sched = np.searchsorted(setup.schedule_t_s, t, side="right") - 1
    k_state = np.maximum(k_state, 0)
    torque = setup.schedule_torque_nm[np.maximum(k_sched, 0)].T  # (n_dof, m)
    th = result.theta_rad[:, idx]
    om = result.omega_rad_per_s[:, idx]
    out = np.empty((system.n_dof, idx.size))
    for r in np.unique(k_state).tolist():  # the samples of each contact state at once
        sel = np.flatnonzero(k_state == r)
        st = tuple(int(s) for s in result.states[r])
        k, c = system.contact_stiffness(st), contact_damping(system, st)
        off = system.contact_offset_torque(st)
        out[:, sel] = minv @ (torque[:, sel] + off[:, None] - k @ th[:, sel] - c @ om[:, sel])
    return out


# -- the run ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TwinSetup:
    """What the twin runs for one recording (see module doc).

    ``shift_s`` is the model time at the recorded release (0, or the hands-on span ``D`` of a
    rocking test): a sample at ``t_s`` from the release is simulated at ``t_s + shift_s``.
    """

    system: System
    setup: ExperimentSetup
    sensor_map: SensorMap
    shift_s: float
    info: dict[str, Any] = field(default_factory=dict)


def twin_setup(measured: MeasuredTest, *, model: str = "rig", params_path: Path | None = None,
               sensor_map: SensorMap | None = None,
               gauges: dict[str, GaugeCalibration] | None = None,
               rocking_start: str = "auto", exact_backend: str = "auto") -> TwinSetup:
    """Model, experiment (recorded masses and arm; rocking aligned) and sensor map of a test.

    ``rocking_start``: ``"hands"`` fits the hand torque on the recorded rocking (needs the rest
    before the hands-on), ``"free"`` fits the state at the hands-off to the free response after
    it (:func:`free_rocking_setup`, a test recorded the paper's way), ``"auto"`` the first where
    the recording allows it, else the second. ``exact_backend``: as :func:`run_against_twin`.
    """
    if rocking_start not in ("auto", "hands", "free"):
        raise ExperimentError(f"rocking_start {rocking_start!r}: must be auto, hands or free")
    system = get_model(model, params_path)
    over = _overrides(measured)
    t_s = measured.t_s(STRAIN_MESSAGE)
    if not (t_s > 0).any():
        raise ExperimentError(f"{measured.source}: no STRAIN samples after the release")
    acc_block = measured.blocks.get(ACCEL_MESSAGE)
    t_end = float(t_s[-1])
    if acc_block is not None and acc_block.t_ns.size:
        t_end = max(t_end, (int(acc_block.t_ns[-1]) - measured.release_t_ns) * 1e-9)
    info: dict[str, Any] = {}
    shift = 0.0
    if measured.experiment == "rocking":
        prelim = build_experiment("rocking", system, **over)
        smap = sensor_map or _calibrate(measured, system, prelim, gauges)
        _, rad0 = _twists(measured, smap)
        rad0 = _masked(rad0, clipped_masks(measured, smap))
        theta_rest, _ = static_equilibrium(system, prelim.torque_after_nm)
        rest_left = float(system.channel("twist_axle_left").evaluate(theta_rest))
        why = ""
        if rocking_start != "free":
            try:
                setup, info = rocking_setup(measured.source, system, dict(over), t_s,
                                            rad0["axle_left"], rest_left, t_end,
                                            ExactSolver(system, exact_backend))
                shift = float(info["rock_cycles"]) / float(info["rock_frequency_hz"])
            except ExperimentError as exc:
                if rocking_start == "hands":
                    raise
                why = str(exc)
        if rocking_start == "free" or why:
            setup, info = free_rocking_setup(measured.source, system, prelim, t_s, rad0, t_end,
                                             exact_backend)
            info["why"] = why or "asked for (rocking_start='free')"
    else:
        setup = build_experiment(measured.experiment, system, **over,
                                 duration_s=max(t_end, 1e-3))
        smap = sensor_map or _calibrate(measured, system, setup, gauges)
    return TwinSetup(system, setup, smap.with_arm(measured.arm_length_m), shift, info)


def run_against_twin(measured: MeasuredTest, *, model: str = "rig",
                     params_path: Path | None = None, sensor_map: SensorMap | None = None,
                     solver: str = "exact",
                     gauges: dict[str, GaugeCalibration] | None = None,
                     rocking_start: str = "auto", exact_backend: str | None = None) -> TestRun:
    """Simulate the recorded test with the twin on the measured timestamps (see module doc).

    Parameters
    ----------
    measured : the recording (:func:`twin.analysis.measured.load_measured`)
    model, params_path : registered model and its parameter file (default: shipped)
    sensor_map : calibration to use; default calibrated on the recording (load step, or the
        rest level for tests without one)
    solver : registered solver name
    gauges : known (shunt, dead-weight) gauge calibrations of the rig file
        (:attr:`twin.analysis.rigfile.RigDescription.gauges`), used unless ``sensor_map``
    rocking_start : how a rocking test's model starts (:func:`twin_setup`)
    exact_backend : the exact solver's loop ("auto", "numba", "numpy";
        :class:`~twin.solvers.exact.solver.ExactSolver`; they agree to rounding). None: as
        :func:`pick_exact_backend` chooses for a process replaying this one test ("numpy"
        skips loading the compiled kernel, about 0.8 s and 70 MB once per process)
    """
    if exact_backend is None:
        exact_backend = pick_exact_backend(measured.experiment, 1)
    ts = twin_setup(measured, model=model, params_path=params_path, sensor_map=sensor_map,
                    gauges=gauges, rocking_start=rocking_start, exact_backend=exact_backend)
    system, setup, smap, shift, setup_info = (ts.system, ts.setup, ts.sensor_map, ts.shift_s,
                                              ts.info)
    t_ns = measured.block(STRAIN_MESSAGE).t_ns
    t_s = measured.t_s(STRAIN_MESSAGE)
    acc_block = measured.blocks.get(ACCEL_MESSAGE)
    acc_t_ns = acc_block.t_ns if acc_block is not None else np.zeros(0, dtype=np.int64)
    acc_t_s = (acc_t_ns - measured.release_t_ns) * 1e-9

    # one solve on the union of the strain and accelerometer times
    t_lo = -shift
    strain_sel = t_s >= t_lo
    acc_sel = acc_t_s >= t_lo
    t_all = np.unique(np.concatenate((t_s[strain_sel], acc_t_s[acc_sel]))) + shift
    t_all = np.clip(t_all, 0.0, setup.duration_s)
    wall0 = time.perf_counter()
    result = solve(system, setup, solver=solver, t_eval_s=t_all, duration_s=setup.duration_s,
                   exact_backend=exact_backend)
    wall = time.perf_counter() - wall0
    pos_strain = np.searchsorted(t_all, t_s[strain_sel] + shift)
    pos_strain = np.clip(pos_strain, 0, t_all.size - 1)

    mv, rad = _twists(measured, smap)
    clip = clipped_masks(measured, smap)
    n = t_s.size
    simulated: dict[str, FloatArray] = {}
    for ch in TWIST_CHANNELS:
        v = np.full(n, np.nan)
        v[strain_sel] = result.channels["twist_" + ch][pos_strain]
        simulated[ch] = v
    gaps: dict[str, FloatArray] = {}
    for c, name in enumerate(result.clearance_names):
        v = np.full(n, np.nan)
        v[strain_sel] = result.gaps_m[c][pos_strain]
        gaps[name] = v
    lash = {c.name: c.lash_m for c in system.clearances}

    accel_measured: dict[str, FloatArray] = {}
    accel_sim: dict[str, FloatArray] = {}
    if acc_block is not None:
        accel_measured = {s: acc_block.values[s] for s in ACCEL_SIGNALS if s in acc_block.values}
        pos_acc = np.clip(np.searchsorted(t_all, acc_t_s[acc_sel] + shift), 0, t_all.size - 1)
        alpha = angular_acceleration(system, setup, result, pos_acc) if pos_acc.size else None
        for sig, a in smap.accel.items():
            if sig not in accel_measured or a.dof not in system.dof_names or alpha is None:
                continue  # the model has no coordinate for this accelerometer
            v = np.full(acc_t_ns.size, np.nan)
            v[acc_sel] = a.sign * a.radius_m * alpha[system.dof(a.dof)]
            accel_sim[sig] = v

    rel = measured.release_t_ns
    to_ns = lambda ts: rel + round((ts - shift) * 1e9)  # noqa: E731
    impacts = tuple(SimImpact(to_ns(i.t_s), i.element, i.side, i.rel_velocity_m_per_s)
                    for i in result.impacts)

    theta_after, state_after = static_equilibrium(system, setup.torque_after_nm)
    rest = {ch: float(system.channel("twist_" + ch).evaluate(theta_after))
            for ch in TWIST_CHANNELS}
    modes = modal_analysis(system, state_after)
    first = modes.modes[next(i for i, m in enumerate(modes.modes) if not m.rigid)]
    axle_hz = {}
    for ch, name in (("axle_left", "axle left"), ("axle_right", "axle right")):
        try:
            axle_hz[ch] = modes.mode(name).frequency_hz
        except Exception:  # a model without named axle modes
            continue
    # lashes only: a stiffness kink (the stiffening tyre) opens and closes no gap
    kinks = system.stiffness_kinks
    lashes = [k for k, name in enumerate(result.clearance_names) if name not in kinks]
    comparison = compare(
        t_s, _masked(rad, clip), simulated, rest_rad=rest, model_first_mode_hz=first.frequency_hz,
        model_axle_mode_hz=axle_hz, sim_state_t_s=np.asarray(result.state_t_s) - shift,
        sim_states=np.asarray(result.states)[:, lashes],
        clearance_names=[result.clearance_names[k] for k in lashes],
    )

    events = _events(measured)
    setup_dict: dict[str, Any] = {
        "masses_kg": list(measured.masses_kg), "arm_length_m": measured.arm_length_m,
        "mean_load_torque_nm": setup.parameters.get("mean_load_torque_nm"),
        "experiment_parameters": dict(setup.parameters),
        "initial_contact_state": list(setup.state0),
        "model_first_mode_hz": first.frequency_hz,
        "model_first_mode_damping_ratio": first.damping_ratio,
        "model_modes_hz": {m.name: m.frequency_hz for m in modes.modes if not m.rigid},
        "model_rest_twist_rad": rest,
        "solver": result.solver, "solve_wall_s": result.solve_wall_s,
        "run_wall_s": wall, "sim_start_t_s": -shift,
        "release": {"method": measured.release_method,
                    "raw_t_ns": measured.release_raw_t_ns,
                    "estimates_ns": dict(measured.release_estimates_ns),
                    "uncertainty_ms": measured.release_uncertainty_ns / 1e6},
        "measured": describe(measured),
        "clipped_samples": {ch: int(c.sum()) for ch, c in clip.items()},
        "provenance": dict(measured.provenance),
    }
    if setup_info:
        setup_dict["rocking"] = setup_info
    return TestRun(
        test_id=measured.test_id, experiment=measured.experiment, source=measured.source,
        model=model, release_t_ns=rel, trigger_t_ns=measured.trigger_t_ns,
        t_ns=np.asarray(t_ns, dtype=np.int64), measured_mv=mv, measured_rad=rad,
        simulated_rad=simulated, gaps_m=gaps, lash_m=lash,
        accel_t_ns=np.asarray(acc_t_ns, dtype=np.int64), accel_measured=accel_measured,
        accel_simulated=accel_sim, impacts=impacts, events=events,
        calibration=smap.to_dict(), comparison=comparison, setup=setup_dict,
    )


def _events(measured: MeasuredTest) -> tuple[MarkedEvent, ...]:
    out: list[MarkedEvent] = []
    if measured.trigger_t_ns is not None:
        trig = next((e for e in measured.events if e.kind == "trigger"), None)
        out.append(MarkedEvent(measured.trigger_t_ns, "trigger", trig.detail if trig else ""))
    out.append(MarkedEvent(measured.release_raw_t_ns, "release_raw",
                           "release as marked by the 50 Hz status edge"))
    out.append(MarkedEvent(measured.release_t_ns, "release",
                           f"release refined ({measured.release_method}, "
                           f"±{measured.release_uncertainty_ns / 1e6:.2f} ms)"))
    for e in measured.events:
        if e.kind == "gap":
            detail = e.detail if e.detail.startswith(e.source) else f"{e.source}: {e.detail}"
            out.append(MarkedEvent(e.t_ns, "gap", detail.strip(": ")))
    return tuple(sorted(out, key=lambda e: e.t_ns))


