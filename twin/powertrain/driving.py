"""Inputs of the paper's driving event (section 5.5): throttle, engine torque, brake and hill.

Pure functions of time or of the state, vectorised over numpy arrays; no I/O, no globals read at
call time. Each has a closed form the tests check:

* :func:`throttle` -- eq. 18, a half-cosine ("sine-smoothed") ramp from eta_i to eta_f;
* :func:`brake_torque` -- eq. 19, a tap ramping to the hold value, released at t_r and re-applied as
  a second ramp that reaches the hold value at t_s;
* :func:`hill_position` -- the vehicle's longitudinal position on the parabolic hill
  ``y = h - 4 h x^2 / w^2`` as a function of the tyre angle without slip. The paper advances it per
  time step, ``x_k = x_{k-1} + r cos(chi_{k-1}) (theta_k - theta_{k-1})`` (implemented in
  :func:`hill_position_stepwise`); that recursion is the explicit Euler rule for
  ``dx/dtheta = r cos(c x)`` with ``c = 8 h / w^2``, whose exact solution is the Gudermannian
  ``c x = gd(c r theta + gd^-1(c x_0))``. The closed form is used in the simulation, so the position
  is a function of the state, independent of the step. Beyond the hill's domain the road goes on
  straight along the tangent at the foot (constant gradient), so the gradient torque stays
  continuous when a run carries the vehicle past x = +-w/2.
* :func:`road_gradient_rad` -- ``chi = -(8 h / w^2) x`` (the paper takes the slope value as the
  angle: 0.2 at x = -w/2, i.e. the quoted 11.46 deg), and :func:`gradient_torque_nm`
  ``T_grad = r m g sin(chi)``.
* :func:`engine_mean_torque_nm` -- bilinear interpolation on an engine map (the paper interpolates
  an empirical map of a typical engine; :data:`ENGINE_MAP` is a documented plausible one), and
  :func:`engine_pulsation_nm` the 3rd/6th/9th-order torques of a six-cylinder four-stroke engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import ExperimentError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ThrottleRamp:
    """Throttle setting eta(t) of eq. 18 (fractions of full throttle, times in s)."""

    eta_initial: float = 0.1  # paper 5.5
    eta_final: float = 0.05  # paper 5.5
    t_start_s: float = 4.0  # t(p), paper 5.5
    duration_s: float = 0.2  # Delta t_eta, paper 5.5


@dataclass(frozen=True)
class BrakeEvent:
    """Brake torque T_b(t) of eq. 19 (total over both hubs, N m)."""

    t_tap_s: float = 4.0  # t(p): the tap starts with the throttle lift, paper 5.5
    t_release_s: float = 4.5  # t(r): released just before, re-applied from here, paper 5.5
    t_hold_s: float = 5.0  # t(s): the second ramp reaches the hold torque, paper 5.5
    hold_torque_nm: float = 600.0  # T_b(s), paper 5.5
    enabled: bool = True


@dataclass(frozen=True)
class Hill:
    """Parabolic hill y = h - 4 h x^2 / w^2 on x in [-w/2, w/2] (paper 5.5)."""

    width_m: float = 100.0
    height_m: float = 5.0
    x0_m: float = -50.0  # x(0) = -w/2: the vehicle starts at the foot, theta_10(0) = 0


@dataclass(frozen=True)
class EngineMap:
    """Mean engine torque T_m(speed, throttle), N m, bilinear in the table (clamped at its edges).

    The default is a plausible part-load map of a 3 l six-cylinder petrol engine: full-load torque
    240-285 N m, motoring (zero throttle) torque -12 to -38 N m from friction and pumping, and, as
    for any throttled engine, torque falling with speed at a fixed small throttle opening. It is
    chosen so that throttle 0.1 at about 2100 rpm gives about 90 N m (enough to crest the hill with
    the speed falling slightly) and throttle 0.05 gives about 15 N m, the "practically zero" torque
    of paper 5.7 that still keeps a small drive load on the gears.
    """

    speed_rad_per_s: tuple[float, ...] = (80.0, 150.0, 220.0, 300.0, 400.0, 500.0, 600.0)
    throttle: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0)
    torque_nm: tuple[tuple[float, ...], ...] = (
        (-12.0, -15.0, -19.0, -23.0, -28.0, -33.0, -38.0),  # throttle 0.00
        (40.0, 28.0, 15.0, 2.0, -10.0, -20.0, -28.0),  # 0.05
        (120.0, 105.0, 88.0, 65.0, 38.0, 18.0, 2.0),  # 0.10
        (180.0, 170.0, 150.0, 125.0, 95.0, 65.0, 40.0),  # 0.20
        (225.0, 240.0, 235.0, 220.0, 190.0, 155.0, 120.0),  # 0.40
        (235.0, 260.0, 270.0, 272.0, 255.0, 230.0, 200.0),  # 0.70
        (240.0, 265.0, 280.0, 285.0, 275.0, 255.0, 225.0),  # 1.00
    )


@dataclass(frozen=True)
class Pulsation:
    """Firing-order torques sum_j A_j sin(j theta_1 + phi_j) of a six-cylinder engine (N = 6).

    The paper writes the phase as ``j theta_1' t``; with the speed varying, the crank (turbine)
    angle theta_1 is the consistent argument (equal to it at constant speed). Amplitudes: gas-torque
    orders of a 3 l six at light load (``reference_torque_nm`` of mean torque), 3rd (firing)
    order dominant.

    The paper gives constant amplitudes. Gas-torque orders, though, grow with cylinder pressure,
    i.e. with the mean (indicated) torque: held constant, at throttle 0.05 (about 15 N m mean)
    they swing the engine torque to about -35 N m and the late impacts then react to them as much
    as to the damping, against the paper's finding that pulsations do not matter. So the
    amplitudes scale with ``max(T_m / reference_torque_nm, motored_fraction)``; the floor keeps
    the compression pulses of a motored engine. ``reference_torque_nm = None`` gives the paper's
    constant amplitudes.
    """

    orders: tuple[float, ...] = (3.0, 6.0, 9.0)  # 0.5 N, N, 1.5 N, paper 5.5
    amplitude_nm: tuple[float, ...] = (40.0, 15.0, 5.0)
    phase_rad: tuple[float, ...] = (0.0, 0.0, 0.0)
    scale: float = 1.0  # 2.0 / 0.5 for the doubled / halved study of paper 5.7
    reference_torque_nm: float | None = 100.0  # mean torque at which amplitude_nm holds
    motored_fraction: float = 0.1  # amplitude share left at or below zero mean torque


@dataclass(frozen=True)
class DrivingEvent:
    """Every input of the driving event; defaults are the paper's values (section 5.5-5.6)."""

    throttle: ThrottleRamp = field(default_factory=ThrottleRamp)
    brake: BrakeEvent = field(default_factory=BrakeEvent)
    hill: Hill = field(default_factory=Hill)
    engine: EngineMap = field(default_factory=EngineMap)
    pulsation: Pulsation = field(default_factory=Pulsation)
    drag_torque_nm: float = 30.0  # D_v: aerodynamic drag and rolling resistance at the tyre
    initial_turbine_speed_rad_per_s: float = 220.0  # paper 5.6
    duration_s: float = 8.0  # paper 5.4


def throttle(t_s: ArrayLike, ramp: ThrottleRamp) -> FloatArray:
    """eta(t) of eq. 18; t shape (n,) -> (n,)."""
    t = np.asarray(t_s, dtype=float)
    d_eta = ramp.eta_initial - ramp.eta_final
    phase = math.pi * (t - ramp.t_start_s) / ramp.duration_s + 0.5 * math.pi
    mid = 0.5 * (ramp.eta_initial + ramp.eta_final) + 0.5 * d_eta * np.sin(phase)
    out = np.where(t < ramp.t_start_s, ramp.eta_initial,
                   np.where(t > ramp.t_start_s + ramp.duration_s, ramp.eta_final, mid))
    return np.asarray(out, dtype=float)


def brake_torque(t_s: ArrayLike, brake: BrakeEvent) -> FloatArray:
    """Total brake torque T_b(t) of eq. 19 (N m); t shape (n,) -> (n,).

    The first ramp would reach the hold torque at t_r; it is cut just before (the paper releases at
    the time step before t_r, here the limit of zero step: T_b drops from the hold value to 0 at
    t_r) and the second ramp starts from 0 at t_r.
    """
    t = np.asarray(t_s, dtype=float)
    b = brake
    if not b.enabled:
        return np.zeros_like(t)
    ramp1 = b.hold_torque_nm * (t - b.t_tap_s) / (b.t_release_s - b.t_tap_s)
    ramp2 = b.hold_torque_nm * (t - b.t_release_s) / (b.t_hold_s - b.t_release_s)
    out = np.where(t < b.t_tap_s, 0.0, np.where(t < b.t_release_s, ramp1,
                   np.where(t <= b.t_hold_s, ramp2, b.hold_torque_nm)))
    return np.asarray(out, dtype=float)


def _gd(u: FloatArray) -> FloatArray:
    """Gudermannian function gd(u) = 2 atan(tanh(u / 2))."""
    return np.asarray(2.0 * np.arctan(np.tanh(0.5 * u)), dtype=float)


def _gd_inv(phi: float) -> float:
    return math.asinh(math.tan(phi))


def hill_position(theta_tyre_rad: ArrayLike, tyre_radius_m: float, hill: Hill) -> FloatArray:
    """Longitudinal position x (m) for tyre angles theta_10 (rad), shape (n,) -> (n,).

    Rolling without slip along the road: dx/dtheta = r cos(chi(x)); beyond x = +-w/2 the gradient
    stays at its value at the foot.
    """
    th = np.asarray(theta_tyre_rad, dtype=float)
    r = tyre_radius_m
    c = 8.0 * hill.height_m / hill.width_m**2
    half = 0.5 * hill.width_m
    if not -half <= hill.x0_m <= half:
        raise ExperimentError(f"hill: start x0_m = {hill.x0_m} is outside [-{half}, {half}] m")
    g0 = _gd_inv(c * hill.x0_m)
    th_end = (_gd_inv(c * half) - g0) / (c * r)  # tyre angle at the far foot (x = +w/2)
    th_beg = (_gd_inv(-c * half) - g0) / (c * r)  # and at the near foot, if rolled back
    on_hill = np.clip(_gd(c * r * np.clip(th, th_beg, th_end) + g0) / c, -half, half)
    r_foot = r * math.cos(c * half)
    out = np.where(th > th_end, half + r_foot * (th - th_end),
                   np.where(th < th_beg, -half + r_foot * (th - th_beg), on_hill))
    return np.asarray(out, dtype=float)


def hill_position_stepwise(theta_tyre_rad: ArrayLike, tyre_radius_m: float,
                           hill: Hill) -> FloatArray:
    """The paper's per-step recursion for x over a sequence of tyre angles, shape (n,) -> (n,)."""
    th = np.asarray(theta_tyre_rad, dtype=float)
    x = np.empty_like(th)
    x[0] = hill.x0_m
    for k in range(1, th.size):
        chi = float(road_gradient_rad(x[k - 1], hill))
        x[k] = x[k - 1] + tyre_radius_m * math.cos(chi) * (th[k] - th[k - 1])
    return x


def road_gradient_rad(x_m: ArrayLike, hill: Hill) -> FloatArray:
    """Road gradient chi(x) = -(8 h / w^2) x on the hill, its foot value beyond; (n,) -> (n,)."""
    x = np.clip(np.asarray(x_m, dtype=float), -0.5 * hill.width_m, 0.5 * hill.width_m)
    return np.asarray(-(8.0 * hill.height_m / hill.width_m**2) * x, dtype=float)


def gradient_torque_nm(x_m: ArrayLike, tyre_radius_m: float, mass_kg: float, g_m_per_s2: float,
                       hill: Hill) -> FloatArray:
    """T_grad = r m g sin(chi(x)) at the tyre (N m, resisting when uphill); (n,) -> (n,)."""
    return np.asarray(tyre_radius_m * mass_kg * g_m_per_s2 * np.sin(road_gradient_rad(x_m, hill)),
                      dtype=float)


def engine_mean_torque_nm(speed_rad_per_s: ArrayLike, eta: ArrayLike,
                          engine: EngineMap) -> FloatArray:
    """T_m(speed, throttle) by bilinear interpolation, clamped to the map; shapes broadcast."""
    w = np.asarray(speed_rad_per_s, dtype=float)
    e = np.asarray(eta, dtype=float)
    ws = np.asarray(engine.speed_rad_per_s)
    es = np.asarray(engine.throttle)
    tab = np.asarray(engine.torque_nm)
    if tab.shape != (es.size, ws.size) or np.any(np.diff(ws) <= 0) or np.any(np.diff(es) <= 0):
        raise ExperimentError(
            "engine map: torque table must be (throttle, speed) on increasing axes"
        )
    wc = np.clip(w, ws[0], ws[-1])
    ec = np.clip(e, es[0], es[-1])
    i = np.clip(np.searchsorted(ws, wc, side="right") - 1, 0, ws.size - 2)
    j = np.clip(np.searchsorted(es, ec, side="right") - 1, 0, es.size - 2)
    fw = (wc - ws[i]) / (ws[i + 1] - ws[i])
    fe = (ec - es[j]) / (es[j + 1] - es[j])
    out = ((1 - fe) * ((1 - fw) * tab[j, i] + fw * tab[j, i + 1])
           + fe * ((1 - fw) * tab[j + 1, i] + fw * tab[j + 1, i + 1]))
    return np.asarray(out, dtype=float)


def pulsation_load_factor(mean_torque_nm: ArrayLike, pulsation: Pulsation) -> FloatArray:
    """Amplitude factor for the engine's mean torque (see :class:`Pulsation`); (n,) -> (n,)."""
    tm = np.asarray(mean_torque_nm, dtype=float)
    if pulsation.reference_torque_nm is None:
        return np.ones_like(tm)
    return np.maximum(tm / pulsation.reference_torque_nm, pulsation.motored_fraction)


def engine_pulsation_nm(theta_turbine_rad: ArrayLike, pulsation: Pulsation,
                        mean_torque_nm: ArrayLike | None = None) -> FloatArray:
    """sum_j s f(T_m) A_j sin(j theta_1 + phi_j) (N m); shapes (n,) -> (n,).

    ``mean_torque_nm`` None: the amplitudes as given (f = 1), else scaled by
    :func:`pulsation_load_factor` of the mean torque at each sample.
    """
    th = np.asarray(theta_turbine_rad, dtype=float)
    out = np.zeros_like(th)
    for j, a, ph in zip(pulsation.orders, pulsation.amplitude_nm, pulsation.phase_rad,
                        strict=True):
        out = out + pulsation.scale * a * np.sin(j * th + ph)
    if mean_torque_nm is None:
        return out
    return np.asarray(out * pulsation_load_factor(mean_torque_nm, pulsation), dtype=float)
