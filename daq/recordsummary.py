"""The typed records of a recording session: who/what the test is (:class:`TestMetadata`)
and what the session produced (:class:`RecordingSummary`). Re-exported by
:mod:`daq.recorder`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = ["RecordingSummary", "TestMetadata"]


@dataclass(frozen=True)
class TestMetadata:
    """Who/what the test is; written to the ``rigtwin.test`` metadata record."""

    __test__ = False  # not a pytest test class

    test_id: int | None = None
    experiment: str = ""
    operator: str = ""
    mass_left_kg: float | None = None
    mass_right_kg: float | None = None
    notes: str = ""

    def to_strings(self) -> dict[str, str]:
        return {k: "" if v is None else str(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class RecordingSummary:
    """What a recording session produced."""

    paths: tuple[Path, ...]
    frames: int
    frames_written: int
    decoded: int
    dropped: dict[str, int]
    unknown_frames: int
    bad_length_frames: int
    bus_errors: int
    rx_overflows: int | None
    bus_down_count: int
    trigger_times_ns: tuple[int, ...]
    start_ns: int | None
    end_ns: int | None
    file_size_bytes: int
    #: frames still queued at the stop and written before closing
    stop_drained_frames: int = 0
    #: counter anomaly kind (daq.codec.COUNTER_KINDS) -> message -> count, non-zero only;
    #: "dropped" counts frames, the others events
    counters: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def format(self) -> str:
        files = ", ".join(str(p) for p in self.paths) or "(no file: trigger never fired)"
        drops = ", ".join(f"{k} {v}" for k, v in self.dropped.items() if v) or "none"
        ovf = "not available" if self.rx_overflows is None else str(self.rx_overflows)
        lines = [
            f"recorded {self.frames} frames ({self.frames_written} written, "
            f"{self.decoded} decoded) over {self.duration_s:.3f} s",
            f"dropped frames: {self.dropped_total} ({drops}); unknown ids: {self.unknown_frames}; "
            f"bad lengths: {self.bad_length_frames}; bus errors: {self.bus_errors}; "
            f"rx overflows: {ovf}; bus down: {self.bus_down_count}x",
        ]
        others = [(k, v) for k, v in self.counters.items() if k != "dropped"]
        if others:
            lines.append("counters: " + "; ".join(
                f"{k.replace('_', ' ')} " + ", ".join(f"{m} {n}" for m, n in sorted(v.items()))
                for k, v in others))
        if self.trigger_times_ns:
            lines.append("trigger at " + ", ".join(
                f"{t / 1e9:.6f} s" for t in self.trigger_times_ns))
        if self.stop_drained_frames:
            lines.append(f"at the stop: {self.stop_drained_frames} queued frames written")
        lines.append(f"file: {files} ({self.file_size_bytes / 1e6:.2f} MB)")
        return "\n".join(lines)
