"""Trigger on the torsion-bar release, with a pre-trigger ring buffer and a post-trigger time.

Pure logic, no I/O: the recorder feeds decoded samples in receive order and asks what to keep.
It behaves like a Vector logging block: a ring buffer holds the last ``pre_s`` seconds while
armed; when the trigger fires, the buffer and the next ``post_s`` seconds are kept.

Two detectors, either or both (``source``):

``release``  falling edge (1 -> 0) of a magnet signal in the status message. Its time is the
             sample time of the first status frame that reports the magnet released.
``accel``    ``|a|`` of a bar-end accelerometer signal rising above ``accel_threshold``; re-armed
             once ``|a|`` has fallen below half the threshold.
``any``      whichever comes first.

Modes: ``single`` writes one file per trigger; ``continuous`` records everything and marks each
trigger with an event.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

from daq.codec import DecodedSample
from daq.errors import ConfigError

TRIGGER_SOURCES = ("release", "accel", "any")
TRIGGER_MODES = ("single", "continuous")
NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class TriggerConfig:
    """What arms the trigger and how much is kept around it."""

    source: str = "any"
    pre_s: float = 1.0
    post_s: float = 5.0
    mode: str = "single"
    accel_threshold_m_per_s2: float = 50.0
    status_message: str = "RIG_STATUS"
    magnet_signals: tuple[str, ...] = ("magnet_left", "magnet_right")
    accel_message: str = "ACCEL"
    accel_signals: tuple[str, ...] = ("bar_left_m_per_s2", "bar_right_m_per_s2")
    #: stop after this many triggers (None: keep re-arming)
    max_triggers: int | None = None

    def __post_init__(self) -> None:
        for name in ("pre_s", "post_s", "accel_threshold_m_per_s2"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"trigger {name} must be a finite number, got "
                                  f"{getattr(self, name)}")
        if self.source not in TRIGGER_SOURCES:
            raise ConfigError(f"trigger source {self.source!r}: expected one of "
                              f"{', '.join(TRIGGER_SOURCES)}")
        if self.mode not in TRIGGER_MODES:
            raise ConfigError(f"trigger mode {self.mode!r}: expected one of "
                              f"{', '.join(TRIGGER_MODES)}")
        if not self.pre_s >= 0:
            raise ConfigError(f"trigger pre-time must be >= 0 s, got {self.pre_s}")
        if not self.post_s > 0:
            raise ConfigError(f"trigger post-time must be > 0 s, got {self.post_s}")
        if not self.accel_threshold_m_per_s2 > 0:
            raise ConfigError("trigger accel threshold must be > 0 m/s^2, got "
                              f"{self.accel_threshold_m_per_s2}")
        if self.max_triggers is not None and self.max_triggers < 1:
            raise ConfigError(f"max triggers must be >= 1, got {self.max_triggers}")

    @property
    def pre_ns(self) -> int:
        return round(self.pre_s * NS_PER_S)

    @property
    def post_ns(self) -> int:
        return round(self.post_s * NS_PER_S)


@dataclass(frozen=True)
class Detection:
    """A release (magnet edge) or an accelerometer threshold crossing."""

    t_ns: int
    kind: str  # "release" | "accel"
    signal: str
    value: float


class ReleaseDetector:
    """Edge detection on the status and accelerometer messages; independent of arming."""

    def __init__(self, config: TriggerConfig) -> None:
        self.config = config
        self._magnet: dict[str, float] = {}
        self._above: dict[str, bool] = {}

    def feed(self, sample: DecodedSample) -> list[Detection]:
        cfg = self.config
        found: list[Detection] = []
        if sample.message == cfg.status_message:
            for name in cfg.magnet_signals:
                value = sample.values.get(name)
                if value is None:
                    continue
                prev = self._magnet.get(name)
                self._magnet[name] = value
                if prev is not None and prev >= 0.5 > value:
                    found.append(Detection(sample.t_ns, "release", name, float(value)))
        elif sample.message == cfg.accel_message:
            thr = cfg.accel_threshold_m_per_s2
            for name in cfg.accel_signals:
                value = sample.values.get(name)
                if value is None:
                    continue
                mag = abs(value)
                above = self._above.get(name, False)
                if not above and mag > thr:
                    self._above[name] = True
                    found.append(Detection(sample.t_ns, "accel", name, float(value)))
                elif above and mag < thr / 2:
                    self._above[name] = False
        return found


@dataclass(frozen=True)
class TriggerFire:
    """The trigger fired: the window to keep is ``[t_ns - pre, t_ns + post]``."""

    index: int
    t_ns: int
    detection: Detection
    window_start_ns: int
    window_end_ns: int


class TriggerController:
    """Arming state machine: armed -> fired (post window) -> armed again / finished."""

    def __init__(self, config: TriggerConfig) -> None:
        self.config = config
        self.detector = ReleaseDetector(config)
        self.fires: list[TriggerFire] = []
        self.active: TriggerFire | None = None

    @property
    def finished(self) -> bool:
        """True once ``max_triggers`` windows are complete."""
        cfg = self.config
        return (cfg.max_triggers is not None and self.active is None
                and len(self.fires) >= cfg.max_triggers)

    def _accepts(self, det: Detection) -> bool:
        return self.config.source == "any" or self.config.source == det.kind

    def feed(self, sample: DecodedSample) -> tuple[list[Detection], TriggerFire | None]:
        """Feed one sample; returns its detections and the trigger if it fired on it."""
        found = self.detector.feed(sample)
        if not found or self.active is not None or self.finished:
            return found, None
        for det in found:
            if self._accepts(det):
                fire = TriggerFire(
                    index=len(self.fires),
                    t_ns=det.t_ns,
                    detection=det,
                    window_start_ns=det.t_ns - self.config.pre_ns,
                    window_end_ns=det.t_ns + self.config.post_ns,
                )
                self.fires.append(fire)
                self.active = fire
                return found, fire
        return found, None

    def window_done(self, now_ns: int) -> TriggerFire | None:
        """Call with the receive time of each frame; returns the window that just closed."""
        fire = self.active
        if fire is not None and now_ns >= fire.window_end_ns:
            self.active = None
            return fire
        return None


T = TypeVar("T")


class PreTriggerRing(Generic[T]):
    """Items keyed by time, holding at least the last ``keep_ns`` (plus ``margin_ns``)."""

    def __init__(self, keep_ns: int, margin_ns: int = 50_000_000) -> None:
        self.keep_ns = keep_ns
        self.margin_ns = margin_ns
        self._items: deque[tuple[int, T]] = deque()

    def __len__(self) -> int:
        return len(self._items)

    def append(self, t_ns: int, item: T) -> None:
        items = self._items
        items.append((t_ns, item))
        horizon = t_ns - self.keep_ns - self.margin_ns
        while items and items[0][0] < horizon:
            items.popleft()

    def drain(self, since_ns: int) -> Iterator[T]:
        """Yield and remove every item, skipping those older than ``since_ns``."""
        items = self._items
        while items:
            t_ns, item = items.popleft()
            if t_ns >= since_ns:
                yield item

    def oldest_ns(self) -> int | None:
        return self._items[0][0] if self._items else None
