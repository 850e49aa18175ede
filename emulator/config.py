"""The emulator's configuration and the report of a run (what a receiver must have seen)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daq.errors import ConfigError
from daq.schema import DEFAULT_DBC
from emulator.faults import FAULT_KINDS, InjectedFault, ScheduledFrame
from emulator.plant import PlantParams, get_experiment
from emulator.sensors import SensorParams


@dataclass(frozen=True)
class EmulatorConfig:
    experiment: str = "mass-release-2"
    seed: int = 0
    pre_s: float = 2.0
    post_s: float = 5.0
    rate_scale: float = 1.0
    faults: tuple[str, ...] = ()
    test_id: int = 1
    dbc_path: Path = DEFAULT_DBC
    sensor: SensorParams = field(default_factory=SensorParams)
    plant: PlantParams = field(default_factory=PlantParams)
    channel: str = ""
    drop_frames: int = 5
    unknown_burst_frames: int = 20
    counter_jump: int = 17
    #: keep computed plans here (keyed by everything they depend on, code included), so a slow
    #: machine (the QEMU test VM) reuses what the host simulated; None: no cache
    cache_dir: Path | None = None
    #: stream from a SCHED_FIFO thread where permitted (the sender mostly sleeps, so this costs
    #: little CPU), so other load on the machine delays frames less
    realtime: bool = False

    def __post_init__(self) -> None:
        for name in ("pre_s", "post_s", "rate_scale"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"{name} must be a finite number, got {getattr(self, name)}")
        if not self.rate_scale > 0:
            raise ConfigError(f"rate_scale must be > 0, got {self.rate_scale}")
        if self.pre_s < 0 or self.post_s <= 0:
            raise ConfigError(f"pre_s must be >= 0 and post_s > 0 (got {self.pre_s}, "
                              f"{self.post_s})")
        for f in self.faults:
            if f not in FAULT_KINDS:
                raise ConfigError(f"unknown fault {f!r}; known: {', '.join(FAULT_KINDS)}")
        if not 0 <= self.test_id <= 65535:
            raise ConfigError(f"test_id must be 0..65535, got {self.test_id}")
        get_experiment(self.experiment)


@dataclass(frozen=True)
class SentFrame:
    frame: ScheduledFrame
    t_ns: int  # epoch ns just before bus.send
    error_s: float  # actual - scheduled send time


@dataclass(frozen=True)
class EmulatorReport:
    config: EmulatorConfig
    start_t_ns: int  # scheduled epoch time of the first frame
    release_t_ns: int  # epoch time of test time 0 (magnet falling edge)
    end_t_ns: int
    frames: tuple[SentFrame, ...]
    faults: tuple[InjectedFault, ...]
    send_error_p50_s: float
    send_error_p99_s: float
    send_error_max_s: float
    completed: bool
    realtime: bool = False

    @property
    def stalled(self) -> bool:
        """Some frame left more than half a counter wrap late: a receiver may then (rightly)
        count lost wraps, so this run is no ground truth for drop counting."""
        wrap_s = 256 / (2000.0 * self.config.rate_scale)
        return self.send_error_max_s > 0.5 * wrap_s

    @property
    def frames_by_id(self) -> dict[int, int]:
        out: dict[int, int] = {}
        for f in self.frames:
            out[f.frame.arbitration_id] = out.get(f.frame.arbitration_id, 0) + 1
        return out

    def expected_dropped(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for f in self.faults:
            if f.expected_dropped:
                out[f.message] = out.get(f.message, 0) + f.expected_dropped
        return out

    def expected_resets(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for f in self.faults:
            if f.expected_resets:
                out[f.message] = out.get(f.message, 0) + f.expected_resets
        return out

    def summary(self) -> dict[str, Any]:
        return {
            "experiment": self.config.experiment,
            "seed": self.config.seed,
            "test_id": self.config.test_id,
            "rate_scale": self.config.rate_scale,
            "frames_sent": len(self.frames),
            "frames_by_id": {f"0x{k:03X}": v for k, v in sorted(self.frames_by_id.items())},
            "release_t_ns": self.release_t_ns,
            "duration_s": (self.end_t_ns - self.start_t_ns) / 1e9,
            "send_error_s": {"p50": self.send_error_p50_s, "p99": self.send_error_p99_s,
                             "max": self.send_error_max_s},
            "faults": [dict(kind=f.kind, t_s=f.t_s, message=f.message, frames=f.frames,
                            expected_dropped=f.expected_dropped,
                            expected_unknown=f.expected_unknown,
                            expected_bad_length=f.expected_bad_length,
                            expected_resets=f.expected_resets, detail=f.detail)
                       for f in self.faults],
            "completed": self.completed,
            "stalled": self.stalled,
        }  # fmt: skip
