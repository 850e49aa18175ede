"""Metrics of one sweep case, computed from its SimulationResult. Nothing here does I/O.

Each metric is registered in :data:`METRICS` with the columns it fills (which may depend on the
model: one peak twist per derived channel) and a function returning one float per column (NaN
where the model lacks what it needs). Closing speeds are |dx/dt| of a clearance at an impact (m/s).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin.model.system import System
from twin.solvers.integrate import Inputs, SimulationResult
from twin.sweep.spec import SweepError

FloatArray = NDArray[np.float64]
NAN = float("nan")


@dataclass(frozen=True)
class MetricContext:
    """What the metrics need beside the result.

    threshold_m_per_s : impacts at or above this closing speed count as clunk impacts
    pinion_dof : the coordinate whose peak angular acceleration is reported
    clunk_clearance : the clearance whose separation marks the clunk (None: the first one)
    """

    system: System
    inputs: Inputs | None  # None: torques not piecewise constant (driving event)
    threshold_m_per_s: float = 0.01
    pinion_dof: str = "fd_pinion"
    clunk_clearance: str | None = None


def clunk_clearance(system: System, name: str | None) -> str:
    if name is None:
        if not system.clearances:
            raise SweepError(f"{system.name}: no clearance, so no clunk")
        return system.clearances[0].name
    system.clearance(name)  # ModelError if unknown
    return name


def _impacts(r: SimulationResult, ctx: MetricContext) -> tuple[float, ...]:
    n = sum(1 for i in r.impacts if abs(i.rel_velocity_m_per_s) >= ctx.threshold_m_per_s)
    return (float(n),)


def _peak_closing(r: SimulationResult, ctx: MetricContext) -> tuple[float, ...]:
    return (max((abs(i.rel_velocity_m_per_s) for i in r.impacts), default=0.0),)


def separated(r: SimulationResult, clearance: str) -> bool:
    return any(e.kind == "separation" and e.element == clearance for e in r.events)


def _separation(r: SimulationResult, ctx: MetricContext) -> tuple[float, ...]:
    name = clunk_clearance(ctx.system, ctx.clunk_clearance)
    t = [e.t_s for e in r.events if e.kind == "separation" and e.element == name]
    return (1.0 if t else 0.0, t[0] if t else NAN)


def _twist_columns(system: System) -> tuple[str, ...]:
    return tuple(f"peak_{c.name}_rad" for c in system.channels)


def _peak_twist(r: SimulationResult, ctx: MetricContext) -> tuple[float, ...]:
    return tuple(float(np.abs(r.channels[c.name]).max()) for c in ctx.system.channels)


def torque_at(inputs: Inputs, t_s: FloatArray, weights: FloatArray) -> FloatArray:
    """``weights @ T(t)``: the scheduled torque seen through a row vector, shape (n,)."""
    k = np.searchsorted(inputs.schedule_t_s, t_s, side="right") - 1
    rows = np.asarray(inputs.schedule_torque_nm, dtype=float) @ weights
    out: FloatArray = rows[np.maximum(k, 0)]
    return out


def contact_forces(system: System, r: SimulationResult) -> FloatArray:
    """Contact force of each clearance on the output grid (N), shape (n_clearance, n)."""
    f = np.zeros_like(r.gaps_m)
    v = np.array([c.gap_vector(system.n_dof) for c in system.clearances]).reshape(
        len(system.clearances), system.n_dof) @ r.omega_rad_per_s
    for k, c in enumerate(system.clearances):
        x, half = r.gaps_m[k], 0.5 * c.lash_m
        up = np.maximum(c.stiffness_n_per_m * (x - half) + c.contact_damping_ns_per_m * v[k], 0)
        lo = np.minimum(c.stiffness_n_per_m * (x + half) + c.contact_damping_ns_per_m * v[k], 0)
        f[k] = np.where(x > half, up, np.where(x < -half, lo, 0.0))
    return f


def pinion_acceleration(r: SimulationResult, ctx: MetricContext) -> FloatArray | None:
    """Angular acceleration of the pinion at the output samples (rad/s2), shape (n,); None
    when the model has no pinion coordinate."""
    s = ctx.system
    if ctx.pinion_dof not in s.dof_names:
        return None
    if ctx.inputs is None:  # no torque schedule: central differences of the sampled speed
        om = r.omega_rad_per_s[s.dof(ctx.pinion_dof)]
        return np.gradient(om, r.t_s) if om.size > 1 else None
    # From the equations of motion on the output grid (a finite difference would smear the
    # impact spikes); the contact law is the memoryless one of twin.model.system. Only the
    # pinion's row of inv(M) is needed (M symmetric: solve for the unit vector).
    e = np.zeros(s.n_dof)
    e[s.dof(ctx.pinion_dof)] = 1.0
    w: FloatArray = np.asarray(np.linalg.solve(s.inertia_kgm2, e), dtype=np.float64)
    g = np.array([c.gap_vector(s.n_dof) for c in s.clearances]).reshape(len(s.clearances),
                                                                        s.n_dof)
    acc: FloatArray = (torque_at(ctx.inputs, r.t_s, w)
                       - (w @ s.damping_nms_per_rad) @ r.omega_rad_per_s
                       - (w @ s.stiffness_nm_per_rad) @ r.theta_rad
                       - (g @ w) @ contact_forces(s, r))
    return acc


def _pinion_accel(r: SimulationResult, ctx: MetricContext) -> tuple[float, ...]:
    acc = pinion_acceleration(r, ctx)
    return (NAN,) if acc is None else (float(np.abs(acc).max()),)


def _contact_energy(r: SimulationResult, ctx: MetricContext) -> tuple[float, ...]:
    s = ctx.system
    total = 0.0
    for k, c in enumerate(s.clearances):
        if c.contact_damping_ns_per_m == 0.0:
            continue  # no dissipation in the contact law: exactly zero
        v = c.gap_vector(s.n_dof) @ r.omega_rad_per_s
        x, half = r.gaps_m[k], 0.5 * c.lash_m
        closed = np.abs(x) > half
        force = contact_forces(s, r)[k]
        spring = c.stiffness_n_per_m * (x - np.sign(x) * half)
        power = np.where(closed, (force - spring) * v, 0.0)  # damper power (clipped law)
        total += float(np.trapezoid(power, r.t_s))
    return (total,)


@dataclass(frozen=True)
class Metric:
    columns: Callable[[System], tuple[str, ...]]
    compute: Callable[[SimulationResult, MetricContext], tuple[float, ...]]
    help: str


def _fixed(*names: str) -> Callable[[System], tuple[str, ...]]:
    return lambda _system: names


# Explicit registry: metric name -> its columns and computation. ``clunk_mass`` (a bisection over
# the released mass, many runs per case) is computed by the runner (twin.sweep.threshold).
METRICS: dict[str, Metric] = {
    "impacts": Metric(_fixed("impacts"), _impacts,
                      "number of impacts at or above the closing-speed threshold"),
    "peak_closing_speed": Metric(_fixed("peak_closing_speed_m_per_s"), _peak_closing,
                                 "largest closing speed of any impact (m/s)"),
    "first_separation": Metric(_fixed("clunk", "first_separation_t_s"), _separation,
                               "clunk: 1 if the clunk clearance separates; its first time (s)"),
    "peak_twist": Metric(_twist_columns, _peak_twist, "peak |twist| per derived channel (rad)"),
    "peak_pinion_acceleration": Metric(_fixed("peak_pinion_acceleration_rad_per_s2"),
                                       _pinion_accel,
                                       "peak |angular acceleration| of the pinion (rad/s2; "
                                       "in a sweep the exact peak of the closed form)"),
    "contact_energy": Metric(_fixed("contact_energy_j"), _contact_energy,
                             "energy dissipated by contact damping (J; 0 without it)"),
}
CLUNK_MASS = "clunk_mass"
CLUNK_MASS_COLUMN = "clunk_mass_kg"
DEFAULT_METRICS = tuple(METRICS)


def check_metrics(names: tuple[str, ...]) -> None:
    known = (*METRICS, CLUNK_MASS)
    for n in names:
        if n not in known:
            raise SweepError(f"unknown metric {n!r}; choose from {', '.join(known)}")
    if len(set(names)) != len(names):
        raise SweepError("a metric is named twice")


def metric_columns(system: System, names: tuple[str, ...]) -> tuple[str, ...]:
    cols: list[str] = []
    for n in names:
        cols += [CLUNK_MASS_COLUMN] if n == CLUNK_MASS else list(METRICS[n].columns(system))
    return tuple(cols)
