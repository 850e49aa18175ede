"""One test measured and simulated side by side: the record replay builds and the outputs consume.

:func:`twin.analysis.replay.run_against_twin` fills a :class:`TestRun` from a recording; the
dashboard (:mod:`twin.views.dashboard`), the PNG report (:mod:`twin.views.report.sheet`), the JSON
summary and the MCAP copy with simulated channels all read it and nothing else. It holds plain
arrays, the typed metrics (:class:`twin.analysis.comparison.Comparison`) and JSON-ready dicts so
that those writers need not know how the twin was run.

Time: ``t_ns`` are the measured STRAIN sample times as recorded (integer ns, the recording's
clock); ``t_s`` is seconds from the release instant, the model's time. Simulated arrays are on the
measured timestamps; before the release they are NaN (the model starts at the release).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.analysis.comparison import Comparison

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Measured twist channels; the model channel of each is ``"twist_" + name``.
TWIST_CHANNELS: tuple[str, ...] = ("axle_left", "axle_right", "output_shaft")
#: STRAIN message signal (bridge output, mV) behind each twist channel.
STRAIN_SIGNALS: dict[str, str] = {
    "axle_left": "axle_left_mV",
    "axle_right": "axle_right_mV",
    "output_shaft": "output_shaft_mV",
}
#: RIG_STATUS.test_state while the bars are rocked by hand (dbc/rig.dbc VAL_ "rocking").
TEST_STATE_ROCKING = 4
#: ACCEL message signals (m/s^2).
ACCEL_SIGNALS: tuple[str, ...] = (
    "bar_left_m_per_s2",
    "bar_right_m_per_s2",
    "pinion_tangential_m_per_s2",
)


@dataclass(frozen=True)
class MarkedEvent:
    """A time mark shown on the plots: trigger, release, dropped frames, ..."""

    t_ns: int
    kind: str
    detail: str = ""


@dataclass(frozen=True)
class SimImpact:
    """A simulated impact (closing contact) at recorded time ``t_ns``."""

    t_ns: int
    element: str
    side: int
    rel_velocity_m_per_s: float


@dataclass(frozen=True)
class TestRun:
    """Measured and simulated channels of one test on the measured timestamps.

    Shapes: ``t_ns`` (n,), every array in ``measured_mv``, ``measured_rad``, ``simulated_rad``
    and ``gaps_m`` (n,); ``accel_t_ns`` (m,) and the arrays of ``accel_measured`` and
    ``accel_simulated`` (m,). Keys of the twist dicts are :data:`TWIST_CHANNELS`; of ``gaps_m``
    and ``lash_m`` the model's clearance names (``parking_pawl``, ``final_drive``); of the accel
    dicts :data:`ACCEL_SIGNALS` (a simulated accelerometer is present only where the model has a
    coordinate for it, NaN before the release).
    """

    test_id: str
    experiment: str
    source: str  # recording path, or "live"
    model: str
    release_t_ns: int
    trigger_t_ns: int | None
    t_ns: IntArray
    measured_mv: dict[str, FloatArray]
    measured_rad: dict[str, FloatArray]
    simulated_rad: dict[str, FloatArray]
    gaps_m: dict[str, FloatArray]
    lash_m: dict[str, float]
    accel_t_ns: IntArray
    accel_measured: dict[str, FloatArray]
    accel_simulated: dict[str, FloatArray]
    impacts: tuple[SimImpact, ...]
    events: tuple[MarkedEvent, ...]
    calibration: dict[str, Any]  # SensorMap.to_dict(): offsets, gains, their source
    comparison: Comparison | None  # the metrics (None: not compared)
    setup: dict[str, Any] = field(default_factory=dict)  # masses, arm, T_M, model modes, solver

    @property
    def t_s(self) -> FloatArray:
        """Seconds from the release, shape (n,)."""
        return np.asarray((self.t_ns - self.release_t_ns) * 1e-9, dtype=np.float64)

    @property
    def accel_t_s(self) -> FloatArray:
        """Seconds from the release for the accelerometer samples, shape (m,)."""
        return np.asarray((self.accel_t_ns - self.release_t_ns) * 1e-9, dtype=np.float64)

    def residual_rad(self, channel: str) -> FloatArray:
        """Measured minus simulated twist of ``channel``, shape (n,); NaN before the release."""
        return self.measured_rad[channel] - self.simulated_rad[channel]

    def summary(self) -> dict[str, Any]:
        """The JSON summary written beside the outputs."""
        return {
            "test_id": self.test_id,
            "experiment": self.experiment,
            "source": self.source,
            "model": self.model,
            "release_t_ns": self.release_t_ns,
            "trigger_t_ns": self.trigger_t_ns,
            "samples": int(self.t_ns.size),
            "setup": self.setup,
            "calibration": self.calibration,
            "comparison": self.comparison.to_dict() if self.comparison is not None else {},
            "simulated_impacts": [
                {"t_s": (i.t_ns - self.release_t_ns) * 1e-9, "element": i.element,
                 "side": i.side, "rel_velocity_m_per_s": i.rel_velocity_m_per_s}
                for i in self.impacts
            ],
            "events": [{"t_ns": e.t_ns, "kind": e.kind, "detail": e.detail} for e in self.events],
        }
