"""The online twin's records: its configuration, how a test was started, and what a step yields.

:class:`OnlineConfig` (frozen, checked on construction), :class:`ReleaseInfo` (one per started
test), :class:`TwinChunk` (one per :meth:`twin.live.online.OnlineTwin.step`) and :func:`concat`
(chunks joined in order). No I/O.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.analysis.testrun import ACCEL_SIGNALS, TWIST_CHANNELS, MarkedEvent, SimImpact
from twin.errors import ExperimentError
from twin.live.rocking import Backfill

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class OnlineConfig:
    """How the twin follows a test.

    Times are test seconds (the model's clock); recorded times are divided by ``time_scale``.
    """

    #: the registered experiment whose load law starts the model, or "auto": rocking when the
    #: last RIG_STATUS before the release says so, else a mass release of the reported masses
    experiment: str = "mass-release-2"
    duration_s: float = 5.0  # simulated time after the release, then the twin re-arms
    time_scale: float = 1.0  # test seconds per recorded second (emulator rate_scale)
    pre_mean_s: float = 0.2  # pre-release window whose mean is the zero offset
    ring_s: float = 0.6  # pre-release history kept (>= pre_mean_s + onset_search_s)
    onset_search_s: float = 0.025  # how far before a candidate the onset may lie (status: 20 ms)
    onset_after_s: float = 0.005  # accelerometer data awaited after a candidate
    onset_sigma: float = 10.0
    onset_floor_m_per_s2: float = 5.0
    accel_threshold_m_per_s2: float = 50.0
    rocking_history_s: float = 12.0  # rocking: history kept for the rest level and the fit
    rocking_rest_min_s: float = 0.1  # rocking: least rest before the hands go on
    mass_left_kg: float | None = None  # used only when no status message came before release
    mass_right_kg: float | None = None
    arm_length_m: float | None = None

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ExperimentError(f"online twin: {f.name} must be finite, got {value}")
        for name in ("duration_s", "time_scale", "pre_mean_s", "onset_after_s", "onset_sigma",
                     "rocking_history_s", "rocking_rest_min_s"):
            if not getattr(self, name) > 0:
                raise ExperimentError(f"online twin: {name} must be > 0, got {getattr(self, name)}")
        if self.ring_s < self.pre_mean_s + self.onset_search_s:
            raise ExperimentError("online twin: ring_s must cover pre_mean_s + onset_search_s")


@dataclass(frozen=True)
class ReleaseInfo:
    """How a test was started: refined release time, its evidence, load and calibration."""

    t_ns: int
    candidate_t_ns: int
    source: str  # what fired first: "accel", "release", "event:trigger", ...
    refined_by: str  # "accel onset" or "candidate" (no onset found)
    mass_left_kg: float
    mass_right_kg: float
    arm_length_m: float
    load_source: str  # "status" or "config"
    calibration: dict[str, dict[str, Any]]
    rocking: dict[str, Any] | None = None  # rocking: the hand-torque fit (twin.analysis.replay)
    experiment: str = ""  # the experiment the model ran (config, or chosen by "auto")


@dataclass(frozen=True)
class TwinChunk:
    """What one step produced.

    Shapes: ``t_ns``, ``rx_t_ns``, ``simulated`` and every array of ``measured_mv``,
    ``measured_rad``, ``simulated_rad`` and ``gaps_m`` (k,); ``accel_t_ns`` and the arrays of
    ``accel`` (m,). ``simulated`` marks the samples with a simulated partner (NaN elsewhere);
    ``measured_rad`` is NaN while no offset is known (no status message yet).
    """

    t_ns: IntArray
    rx_t_ns: IntArray
    measured_mv: dict[str, FloatArray]
    measured_rad: dict[str, FloatArray]
    simulated: NDArray[np.bool_]
    simulated_rad: dict[str, FloatArray]
    gaps_m: dict[str, FloatArray]
    impacts: tuple[SimImpact, ...]
    accel_t_ns: IntArray
    accel: dict[str, FloatArray]
    events: tuple[MarkedEvent, ...]
    release: ReleaseInfo | None  # set in the chunk where a test starts
    backfill: Backfill | None = None  # rocking: simulated hands-on phase, with the release

    @property
    def size(self) -> int:
        return int(self.t_ns.size)


def _cat(parts: list[Any], dtype: Any) -> Any:
    return np.concatenate([np.asarray(p, dtype=dtype) for p in parts]) if parts else \
        np.zeros(0, dtype=dtype)


def concat(chunks: Iterable[TwinChunk]) -> TwinChunk:
    """One chunk holding all of ``chunks`` in order (release: the first one set)."""
    cs = list(chunks)
    clearances = list(cs[0].gaps_m) if cs else []
    return TwinChunk(
        _cat([c.t_ns for c in cs], np.int64), _cat([c.rx_t_ns for c in cs], np.int64),
        {ch: _cat([c.measured_mv[ch] for c in cs], float) for ch in TWIST_CHANNELS},
        {ch: _cat([c.measured_rad[ch] for c in cs], float) for ch in TWIST_CHANNELS},
        _cat([c.simulated for c in cs], bool),
        {ch: _cat([c.simulated_rad[ch] for c in cs], float) for ch in TWIST_CHANNELS},
        {g: _cat([c.gaps_m[g] for c in cs], float) for g in clearances},
        tuple(i for c in cs for i in c.impacts),
        _cat([c.accel_t_ns for c in cs], np.int64),
        {s: _cat([c.accel[s] for c in cs], float) for s in ACCEL_SIGNALS},
        tuple(e for c in cs for e in c.events),
        next((c.release for c in cs if c.release is not None), None),
        next((c.backfill for c in cs if c.backfill is not None), None),
    )
