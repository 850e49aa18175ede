"""The records an identification returns (:class:`IdentifyResult` and its parts)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FittedValue:
    name: str
    group: str
    start: float
    value: float
    se: float  # standard error (from the Jacobian; a lower bound, see the module doc)
    informed_by: tuple[str, ...]  # the recordings whose experiment informs it

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "group": self.group, "start": self.start,
                "value": self.value, "se": self.se, "informed_by": list(self.informed_by)}


@dataclass(frozen=True)
class ChannelFit:
    recording: str
    channel: str
    window_s: tuple[float, float]
    before: float  # NRMSE with the start parameters
    after: float  # NRMSE with the identified parameters
    held_out: bool = False


@dataclass(frozen=True)
class CycleCompare:
    """Per-cycle first-mode figures on the left axle: measured and simulated."""

    recording: str
    measured_hz: float
    simulated_hz: float
    measured_damping: tuple[float, ...]  # cycles 1-3
    simulated_damping: tuple[float, ...]


@dataclass(frozen=True)
class Trace:
    """Calibrated measured twist and the twin's before/after on the cost grid, per channel."""

    recording: str
    held_out: bool
    t_s: FloatArray  # (n,) from the release
    measured_rad: dict[str, FloatArray]  # channel -> (n,)
    before_rad: dict[str, FloatArray]
    after_rad: dict[str, FloatArray]


@dataclass(frozen=True)
class IdentifyResult:
    values: tuple[FittedValue, ...]
    correlation: FloatArray  # (p, p)
    nrmse: tuple[ChannelFit, ...]
    cycles: tuple[CycleCompare, ...]
    warnings: tuple[str, ...]
    refused: tuple[str, ...]
    recordings: tuple[str, ...]
    held_out: tuple[str, ...]
    cost_before: float
    cost_after: float
    n_solves: int
    solve_wall_s: float
    wall_s: float
    setup_solves: int = 0  # short runs of rocking tests' state fits, not in n_solves
    document: dict[str, Any] = field(repr=False, default_factory=dict)  # the identified file
    traces: tuple[Trace, ...] = field(repr=False, default=())
    # combinations the data fix better than their parts (twin.identify.combined); not file keys
    combined: tuple[FittedValue, ...] = ()
    held: tuple[tuple[str, float], ...] = ()  # values known from elsewhere, held (--set)

    def value(self, name: str) -> FittedValue:
        return next(v for v in self.values if v.name == name)

    def to_dict(self) -> dict[str, Any]:
        return {
            "values": [v.to_dict() for v in self.values],
            "held": dict(self.held),
            "combined": [v.to_dict() for v in self.combined],
            "correlation": self.correlation.tolist(),
            "nrmse": [{"recording": c.recording, "channel": c.channel,
                       "window_s": list(c.window_s), "before": c.before, "after": c.after,
                       "held_out": c.held_out} for c in self.nrmse],
            "cycles": [{"recording": c.recording, "measured_hz": c.measured_hz,
                        "simulated_hz": c.simulated_hz,
                        "measured_damping": list(c.measured_damping),
                        "simulated_damping": list(c.simulated_damping)} for c in self.cycles],
            "warnings": list(self.warnings), "refused": list(self.refused),
            "recordings": list(self.recordings), "held_out": list(self.held_out),
            "cost_before": self.cost_before, "cost_after": self.cost_after,
            "n_solves": self.n_solves, "setup_solves": self.setup_solves,
            "solve_wall_s": self.solve_wall_s, "wall_s": self.wall_s,
        }
