"""A rocking test's twin for the identification: the state at the hands-off fitted to the free
response (:func:`twin.analysis.freestate.fit_free_state`) from a start that rocks as the test.

The free-state fit searches along the twin's lowest modes of one contact state, from its guess.
From the rest (replay's guess for a test recorded from the hands-off on) it stays in the loaded
contact state and never reaches the far flank the rocking bangs on, so the lashes cannot show.
Where the hands-on phase is recorded, the hand-fitted twin (replay's ``rocking_start="hands"``)
gives states that do rock across the lashes: its states within half a first-mode period of its
hands-off are candidates (:data:`CANDIDATE_SPAN_S`), each scored by one free response over the
fit window, and the best one starts the free-state fit. Without a hands-on phase the rest is
the guess, as in replay.

For the identification that state is then a free value like the model's (:class:`RockingAnchor`):
the free-state fit's answer moved along the same lowest modes, so the lashes and the state at
the hands-off are fitted together and a new lash costs one run, not a new set-up. No I/O beyond
the recording already loaded.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from twin.analysis.calibration import SensorMap
from twin.analysis.freestate import (
    FREE_WINDOW_S,
    closest_free_response,
    contact_state,
    fit_free_state,
    free_modes,
)
from twin.analysis.measured import STRAIN_MESSAGE, MeasuredTest
from twin.analysis.replay import TwinSetup, clipped_masks, twin_setup
from twin.analysis.rigfile import GaugeCalibration
from twin.analysis.testrun import TWIST_CHANNELS
from twin.errors import ExperimentError
from twin.model.system import System
from twin.solvers.exact.solver import ExactSolver
from twin.solvers.integrate import solve

FloatArray = NDArray[np.float64]

CANDIDATE_SPAN_S = 0.35  # about half the first mode's period (1.4 Hz) either side
N_CANDIDATES = 15
ANCHOR_ANGLE_RAD = 1e-3  # the most a unit of an anchor's state turns a part (0.06 deg)
FLANK_SHIFT_MASS = 1e-9  # kinetic metric against the springs' in flank_shift (relative)


def _measured_rad(measured: MeasuredTest, smap: SensorMap
                  ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    block = measured.block(STRAIN_MESSAGE)
    clip = clipped_masks(measured, smap)
    rad = {}
    for ch in TWIST_CHANNELS:
        v = smap.to_rad(ch, block.signal(smap.calibration(ch).signal))
        rad[ch] = np.where(clip[ch], np.nan, v)
    return measured.t_s(STRAIN_MESSAGE), rad


def rocking_twin(measured: MeasuredTest, params_path: Path,
                 gauges: dict[str, GaugeCalibration] | None,
                 window_s: float = FREE_WINDOW_S) -> TwinSetup:
    """The twin of a rocking test from its hands-off on (model time 0 there), the state fitted
    to the free response over ``window_s`` (see the module doc). ``info["start"]`` says how."""
    try:
        hands = twin_setup(measured, params_path=params_path, gauges=gauges,
                           rocking_start="hands")
    except ExperimentError:  # recorded the paper's way: no hands-on phase, the rest is the guess
        return twin_setup(measured, params_path=params_path, gauges=gauges,
                          rocking_start="free")
    system, smap = hands.system, hands.sensor_map
    t_s, rad = _measured_rad(measured, smap)
    q = hands.setup.torque_after_nm
    n = system.n_dof
    rows = {ch: system.channel("twist_" + ch).evaluate(np.eye(n)) for ch in TWIST_CHANNELS}
    taus = hands.shift_s + np.linspace(-CANDIDATE_SPAN_S, CANDIDATE_SPAN_S, N_CANDIDATES)
    cand = solve(system, hands.setup, t_eval_s=taus, duration_s=float(taus[-1]))
    solver = ExactSolver(system)
    best, _ = closest_free_response(system, solver, q, rows, t_s, rad, cand.theta_rad,
                                    cand.omega_rad_per_s, window_s=window_s, centred=True)
    valid = {ch: np.isfinite(v) for ch, v in rad.items()}
    fs = fit_free_state(system, solver, q, rows, t_s, rad, valid,
                        cand.theta_rad[:, best], cand.omega_rad_per_s[:, best],
                        window_s=window_s, source=measured.source)
    setup = replace(hands.setup, torque_before_nm=q, theta0_rad=fs.theta_rad,
                    omega0_rad_per_s=fs.omega_rad_per_s, state0=fs.state,
                    schedule_t_s=np.zeros(1), schedule_torque_nm=q[None, :].copy(),
                    duration_s=max(hands.setup.duration_s - hands.shift_s, 1e-3))
    info = {"start": "free response from the hand-fitted rocking",
            "candidate_offset_s": float(taus[best] - hands.shift_s),
            "free_window_nrmse": fs.nrmse, "free_solves": fs.solves + taus.size}
    return TwinSetup(system, setup, smap, 0.0, info)


@dataclass(frozen=True)
class RockingAnchor:
    """A rocking test's twin at the hands-off (``twin``, from :func:`rocking_twin`) and the
    directions its state is fitted along: ``phi`` (n_dof, k) mass-normalised lowest modes of
    its contact state, ``omega_scale`` (k,) rad/s per mode (velocities are amplitudes times
    it), ``x_scale`` (2k,) a modal amplitude that moves the twist by the measured range."""

    twin: TwinSetup
    phi: FloatArray
    omega_scale: FloatArray
    x_scale: FloatArray
    lash_m: tuple[float, ...] = ()  # the anchor's clearances' lashes (its system's)

    @property
    def n_state(self) -> int:
        return int(self.x_scale.size)

    def start(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """theta, omega (n_dof,) at the hands-off for state values ``x`` (2k,) (0: the anchor),
        in units of :attr:`x_scale`."""
        k = self.phi.shape[1]
        a = np.asarray(x, dtype=float) * self.x_scale
        setup = self.twin.setup
        return (setup.theta0_rad + self.phi @ a[:k],
                setup.omega0_rad_per_s + self.phi @ (self.omega_scale * a[k:]))

    def setup_for(self, system: System, x: FloatArray) -> TwinSetup:
        """The anchor's run on ``system`` (the same coordinates, other values) from state ``x``:
        the mean load of ``system`` after the hands-off."""
        if system.n_dof != self.phi.shape[0]:
            raise ExperimentError(f"rocking anchor of {system.n_dof} coordinates: the anchor has "
                                  f"{self.phi.shape[0]}")
        th, om = self.start(x)
        if self.lash_m:
            th = th + flank_shift(system, th, self.lash_m)
        q = np.zeros(system.n_dof)
        if system.load is not None:
            for dof in system.load.dofs:
                q[dof] = system.load.torque_sign * system.load.mean_load_torque_nm
        setup = replace(self.twin.setup, theta0_rad=th, omega0_rad_per_s=om,
                        state0=contact_state(system, th), torque_before_nm=q,
                        torque_after_nm=q, schedule_t_s=np.zeros(1),
                        schedule_torque_nm=q[None, :].copy())
        info = {**self.twin.info, "start": "anchored: " + str(self.twin.info.get("start")),
                "free_solves": 0}  # no set-up of its own
        return TwinSetup(system, setup, self.twin.sensor_map, 0.0, info)


def rocking_anchor(measured: MeasuredTest, twin: TwinSetup,
                   window_s: float = FREE_WINDOW_S) -> RockingAnchor:
    """The anchor of a rocking test's twin (see :class:`RockingAnchor`); the amplitude scale
    from the measured twist over ``window_s`` after the hands-off."""
    system = twin.system
    phi, hz = free_modes(system, tuple(twin.setup.state0))
    t_s, rad = _measured_rad(measured, twin.sensor_map)
    win = (t_s >= 0.0) & (t_s <= window_s)
    rows = np.array([system.channel("twist_" + ch).evaluate(np.eye(system.n_dof))
                     for ch in TWIST_CHANNELS])
    scale = max(float(np.nanmax(rad[ch][win]) - np.nanmin(rad[ch][win]))
                for ch in TWIST_CHANNELS)
    gain = np.abs(rows @ phi).max(axis=0)
    # a mode the gauges barely see (the driveline floating in an open lash) moves the parts by
    # at most ANCHOR_ANGLE_RAD per unit, not by whatever it takes to twist a gauge
    xs = np.minimum(max(scale, 1e-9) / np.maximum(gain, 1e-12),
                    ANCHOR_ANGLE_RAD / np.maximum(np.abs(phi).max(axis=0), 1e-12))
    return RockingAnchor(twin, phi, 2 * np.pi * np.maximum(hz, 0.5), np.r_[xs, xs],
                         tuple(c.lash_m for c in system.clearances))


def flank_shift(system: System, theta_rad: FloatArray, lash_m: Sequence[float]) -> FloatArray:
    """The move (n_dof,) that keeps a configuration ``theta_rad`` (n_dof,) where it is against
    its flanks when the clearances' lashes change from ``lash_m`` to ``system``'s.

    The dead zones are centred (a flank at half the lash either side), so a new lash moves the
    flanks, and an anchored state would start pressed into a flank or off it: a spurious clunk
    at t = 0 that swamps what the lash changes (a 0.1 % lash step meant about 400 N at the
    pawl). A closed clearance keeps its penetration past the flank, an open one its fraction
    of the gap; the parts move rigidly where they can: the least spring energy (plus a little
    of the kinetic metric, for the floating pieces) under those gap constraints. Stiffness
    kinks (the stiffening tyre) are not flanks: they take no constraint.
    """
    rows, dx = [], []
    for c, old in zip(system.clearances, lash_m, strict=True):
        if not c.counts_impacts:
            continue
        x = float(c.displacement_m(theta_rad))
        closed = abs(x) > 0.5 * old
        rows.append(c.gap_vector(system.n_dof))
        dx.append(np.sign(x) * 0.5 * (c.lash_m - old) if closed
                  else x * (c.lash_m / old - 1.0) if old > 0 else 0.0)
    if not rows or not np.any(dx):
        return np.zeros(system.n_dof)
    k = system.contact_stiffness((0,) * len(system.clearances))
    m = system.inertia_kgm2
    a = k + FLANK_SHIFT_MASS * (np.trace(k) / np.trace(m)) * m
    g = np.array(rows)
    kkt = np.block([[a, g.T], [g, np.zeros((g.shape[0], g.shape[0]))]])
    sol = np.linalg.lstsq(kkt, np.r_[np.zeros(system.n_dof), dx], rcond=None)[0]
    out: FloatArray = sol[:system.n_dof]
    return out
