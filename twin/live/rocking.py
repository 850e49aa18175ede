"""How the online twin starts a rocking test (experiment III) at the hands-off.

A rocking test has no load step: the hands rock the bars for a few cycles and let go. At the
hands-off (the release the online twin detects) this module

* finds the rest before the hands went on in the STRAIN history (:func:`rest_before_hands_on`),
  whose mean becomes the zero offsets;
* fits the hand torque on the measured left-axle rocking with the replay's own routine
  (:func:`twin.analysis.replay.rocking_setup`), and runs the model through the rocking, which gives
  the state at the hands-off and the simulated hands-on phase (:func:`fit_rocking`) that the
  dashboard draws back in time (:class:`Backfill`).

No I/O; errors come back as a message for the caller's error list.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.analysis.measured import strain_limits
from twin.analysis.onset import motion_onset
from twin.analysis.rigfile import shipped_rig
from twin.analysis.testrun import TWIST_CHANNELS, SimImpact
from twin.errors import ExperimentError, SolverError
from twin.experiments.registry import ExperimentSetup
from twin.model.system import System
from twin.solvers.exact.solver import ExactSolver

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
STRAIN_ORDER = ("axle_left", "axle_right", "output_shaft")


def history_arrays(items: Iterable[tuple[int, tuple[float, float, float]]]
                   ) -> tuple[IntArray, FloatArray]:
    """STRAIN history as arrays sorted by time: t_ns (n,) and mV (n, 3) in STRAIN_ORDER."""
    rows = sorted(items)
    t = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
    return t, np.array([r[1] for r in rows], dtype=float).reshape(len(rows), 3)


@dataclass(frozen=True)
class Backfill:
    """The model's run through a rocking test's hands-on phase, sent once at the hands-off.

    Shapes: ``t_ns`` and every array of ``measured_rad``, ``simulated_rad`` and ``gaps_m``
    (k,): the STRAIN samples from the fitted hands-on to the hands-off, measured with the
    test's offsets.
    """

    t_ns: IntArray
    measured_rad: dict[str, FloatArray]
    simulated_rad: dict[str, FloatArray]
    gaps_m: dict[str, FloatArray]
    impacts: tuple[SimImpact, ...]

    @property
    def size(self) -> int:
        return int(self.t_ns.size)


@dataclass(frozen=True)
class RockingStart:
    """The model at the hands-off: setup (time 0 = hands-on), fit, state, and the backfill."""

    setup: ExperimentSetup
    fit: dict[str, Any]
    theta_rad: FloatArray  # (n_dof,)
    omega_rad_per_s: FloatArray  # (n_dof,)
    state: tuple[int, ...]
    shift_s: float  # model time at the hands-off
    backfill: Backfill


@functools.cache
def axle_clip_mv() -> tuple[float, float]:
    """The left-axle gauge's clip levels (mV) in the shipped DBC, the live twin's layout."""
    return strain_limits(shipped_rig()).get("axle_left_mV", (-np.inf, np.inf))


def rest_before_hands_on(t: IntArray, v: FloatArray, rel_ns: int, *, rest_min_s: float,
                         pre_mean_s: float, ns_per_s: float) -> FloatArray | str:
    """Mean mV (3,) of the rest before the rocking began, or why there is none.

    ``t`` (n,) and ``v`` (n, 3) are the STRAIN history before the hands-off
    (:func:`history_arrays`).

    The motion onset is where the left axle first leaves the level of the oldest
    ``rest_min_s`` (:func:`twin.analysis.onset.motion_onset`). The rest window is the last
    ``pre_mean_s`` before it, or before the twist first creeps away by 1 % of the rocking's
    range if that is earlier (10 ms margin); it must last ``rest_min_s`` and be still
    (peak-to-peak under 2 % of the rocking's), or the twin joined mid-rocking.
    """
    need = round(rest_min_s * ns_per_s)
    why = (f"rocking test released at {rel_ns} ns: no {rest_min_s:g} s of rest before the "
           "hands went on in the live history (start the twin before the rocking); test skipped")
    if t.size < 20 or int(t[0]) > rel_ns - need:
        return why
    early = t < t[0] + need
    k = motion_onset(v[:, 0], early)
    onset = int(t[k]) if k is not None else rel_ns
    # a hand pushes smoothly: the twist creeps away from the rest before the onset rule
    # fires, so the rest ends where it first leaves the early level by 1 % of the rocking's
    # range (the stillness test below allows 2 %)
    dev = np.abs(v[:, 0] - float(np.median(v[early, 0])))
    moved = np.flatnonzero((dev > 0.01 * float(np.ptp(v[:, 0]))) & (t < onset))
    hi = min(onset, int(t[moved[0]]) if moved.size else onset) - round(0.01 * ns_per_s)
    lo = max(int(t[0]), hi - round(pre_mean_s * ns_per_s))
    win = (t >= lo) & (t < hi)
    if (hi - int(t[0]) < need or not win.any()
            or np.ptp(v[win, 0]) > 0.02 * float(np.ptp(v[:, 0]))):
        return why
    return np.asarray(v[win].mean(axis=0), dtype=float)


def fit_rocking(t: IntArray, v: FloatArray, rel_ns: int, *, system: System,
                solver: ExactSolver, rest: ExperimentSetup, load: tuple[float, float, float],
                offsets_mv: dict[str, float], gains_mv_per_rad: dict[str, float],
                rows: dict[str, FloatArray], gap_rows: FloatArray, duration_s: float,
                ns_per_s: float) -> RockingStart | str:
    """Fit the hand torque on the measured rocking and run the model to the hands-off.

    ``t`` (n,) and ``v`` (n, 3) are the STRAIN history before the hands-off; ``rest`` is the
    rocking experiment at rest under the mean load; ``load`` is (mass left, mass right, arm);
    ``rows`` are the twist-channel rows (n_dof,) and ``gap_rows`` (n_clear, n_dof). Returns the
    start, or why the fit failed.
    """
    # The replay's fit, shared. Its modules (scipy) take ~0.3 s to import and only a rocking test
    # needs them (OnlineTwin._warm_up loads them early when it may rock): lazy, for start-up.
    from twin.analysis.replay import rocking_setup

    t_s = (t - rel_ns).astype(float) / ns_per_s
    axle = (v[:, 0] - offsets_mv["axle_left"]) / gains_mv_per_rad["axle_left"]
    lo, hi = axle_clip_mv()  # clipped samples: left out of the hand fit, as in the replay
    axle = np.where((v[:, 0] <= lo) | (v[:, 0] >= hi), np.nan, axle)
    rest_rad = float(rows["axle_left"] @ rest.theta0_rad)
    m_l, m_r, arm = load
    over = {"mass_left_kg": m_l, "mass_right_kg": m_r, "arm_length_m": arm}
    try:
        setup, fit = rocking_setup(f"rocking test released at {rel_ns} ns", system, over, t_s,
                                   axle, rest_rad, duration_s, exact_solver=solver)
        shift = float(fit["rock_cycles"]) / float(fit["rock_frequency_hz"])
        on = t_s + shift >= 0.0  # the history from the fitted hands-on
        raw = solver.run(setup.theta0_rad, setup.omega0_rad_per_s, setup.state0,
                         setup.schedule_t_s, setup.schedule_torque_nm,
                         np.r_[t_s[on] + shift, shift], shift)
    except (ExperimentError, SolverError) as exc:
        return f"{exc}; test skipped"
    theta = raw.theta_rad[:, :-1]
    clearances = tuple(c.name for c in system.clearances)
    backfill = Backfill(
        t[on],
        {ch: (v[on, i] - offsets_mv[ch]) / gains_mv_per_rad[ch]
         for i, ch in enumerate(STRAIN_ORDER)},
        {ch: rows[ch] @ theta for ch in TWIST_CHANNELS},
        {c: gap_rows[i] @ theta for i, c in enumerate(clearances)},
        tuple(SimImpact(rel_ns + round((e.t_s - shift) * ns_per_s), clearances[e.clearance],
                        e.new_side, e.rel_velocity_m_per_s)
              for e in raw.events if e.new_side != 0))
    return RockingStart(setup, fit, raw.theta_rad[:, -1].copy(),
                        raw.omega_rad_per_s[:, -1].copy(),
                        tuple(int(s) for s in raw.states[-1]), shift, backfill)
