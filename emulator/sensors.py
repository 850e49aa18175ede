"""Sensor chain of the emulated rig: DBC packing, ADC quantisation, accelerometer ringing.

Pure functions (no I/O); the emulator draws the per-channel values from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SensorParams:
    """Nominal sensor chain; per-channel values are drawn around these from the seed."""

    strain_gain_mv_per_rad: tuple[float, float, float] = (5000.0, 1200.0, 1200.0)  # os, L, R
    strain_gain_spread: float = 0.03  # seed 0: the nominal gains; other seeds +- this
    #: +1 / -1 per gauge: a bridge wired the other way reads negative under load (issue 14)
    bridge_sign: tuple[float, float, float] = (1.0, 1.0, 1.0)
    strain_offset_mv: float = 0.3  # std of the bridge offset
    strain_noise_mv: float = 0.004
    strain_delay_s: float = 150e-6
    accel_noise_m_per_s2: float = 0.3
    accel_delay_s: float = 50e-6
    accel_resonance_hz: tuple[float, float] = (1200.0, 1800.0)  # drawn uniformly
    accel_resonance_damping: float = 0.02
    release_shock_m_per_s2: float = 150.0  # bar end, magnet letting go
    release_shock_decay_s: float = 1.5e-3
    impact_ring_pinion_per_m_per_s: float = 3000.0  # ringing amplitude per closing speed
    impact_ring_bar_per_m_per_s: float = 100.0
    #: the RIG_STATUS magnet edge comes this long before the masses actually drop (the
    #: controller reports the switch-off, the magnets' flux takes time to decay); < 0: after
    status_lead_s: float = 0.0

    def __post_init__(self) -> None:
        if any(s not in (1.0, -1.0) for s in self.bridge_sign):
            raise ConfigError(f"sensor: bridge_sign must be +1 or -1 each, got {self.bridge_sign}")
        if not (math.isfinite(self.status_lead_s) and abs(self.status_lead_s) <= 0.05):
            raise ConfigError(f"sensor: status_lead_s must be within +-50 ms, got "
                              f"{self.status_lead_s}")
        if not (math.isfinite(self.accel_noise_m_per_s2) and self.accel_noise_m_per_s2 >= 0):
            raise ConfigError("sensor: accel_noise_m_per_s2 must be >= 0")



def pack_frames(message: Any, values: dict[str, NDArray[Any]], n: int) -> list[bytes]:
    """Vectorised little-endian packing of raw integer signal values into frame payloads."""
    word = np.zeros(n, dtype=np.uint64)
    for sig in message.signals:
        if sig.byte_order != "little_endian":
            raise ConfigError(f"{message.name}.{sig.name}: only little-endian signals supported")
        raw = np.asarray(values.get(sig.name, np.zeros(n)), dtype=np.int64)
        mask = (1 << sig.length) - 1
        word |= (raw.astype(np.uint64) & np.uint64(mask)) << np.uint64(sig.start)
    return [int(w).to_bytes(8, "little")[: message.length] for w in word]


def quantise(sig: Any, phys: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Physical -> raw integer at the DBC scale, clipped to the signal's range."""
    lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    raw = np.rint((phys - sig.offset) / sig.scale)
    clipped = (raw < lo) | (raw > hi)
    return np.clip(raw, lo, hi).astype(np.int64), clipped


def damped_ring(
    t: FloatArray, t0: float, amp: float, f_hz: float, zeta: float = 0.02
) -> FloatArray:
    """Damped cosine started at t0 (zero before), evaluated at t (n,) -> (n,)."""
    out = np.zeros(len(t))
    tau = t - t0
    wn = 2 * math.pi * f_hz
    sel = (tau > 0) & (tau < 8.0 / (zeta * wn))
    wd = wn * math.sqrt(1 - zeta * zeta)
    out[sel] = amp * np.exp(-zeta * wn * tau[sel]) * np.sin(wd * tau[sel] + 0.5 * math.pi)
    return out

