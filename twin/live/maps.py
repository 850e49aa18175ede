"""The linear maps the online twin applies: sensor gains (mV/rad), the model rows of the twist
channels, and the torque schedule seen from the carried model time. No I/O."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from twin.analysis.calibration import nominal_sensor_map
from twin.analysis.testrun import TWIST_CHANNELS
from twin.errors import ExperimentError
from twin.experiments.registry import ExperimentSetup
from twin.model.system import FloatArray, System


def nominal_gains() -> tuple[dict[str, float], str]:
    """Gains of twin.analysis.calibration's nominal map."""
    return gains_from_sensor_map(nominal_sensor_map()), "nominal sensor map"


def gains_from_sensor_map(sensor_map: Any) -> dict[str, float]:
    """Gain (mV/rad) of each twist channel of an object with ``to_rad(channel, mv)``."""
    out = {}
    for ch in TWIST_CHANNELS:
        r = np.asarray(sensor_map.to_rad(ch, np.array([0.0, 1.0])), dtype=float)
        slope = float(r[1] - r[0])
        if not math.isfinite(slope) or slope == 0.0:
            raise ExperimentError(f"sensor map: channel {ch!r} has no finite, non-zero gain")
        out[ch] = 1.0 / slope
    return out


def channel_row(system: System, name: str) -> FloatArray:
    """The row g (n_dof,) with ``g @ theta`` = channel ``name`` of ``system``."""
    ch = system.channel(name)
    g = np.zeros(system.n_dof)
    for d, c in zip(ch.dofs, ch.coefficients, strict=True):
        g[d] += c
    return g


def shifted_schedule(setup: ExperimentSetup, t0_s: float, span_s: float
                     ) -> tuple[FloatArray, FloatArray]:
    """The setup's torque schedule seen from ``t0_s`` over ``span_s`` (times from 0).

    Returns (times (j,), torques (j, n_dof)): the torque acting at t0_s, then every later
    change before t0_s + span_s.
    """
    ts = setup.schedule_t_s
    k0 = int(np.searchsorted(ts, t0_s, side="right")) - 1
    later = np.flatnonzero((ts > t0_s) & (ts < t0_s + span_s))
    idx = np.concatenate(([max(k0, 0)], later)).astype(int)
    times = np.concatenate(([0.0], ts[later] - t0_s))
    return times, setup.schedule_torque_nm[idx]
