"""Fault injection into the emulator's frame plan, with the ground truth a recorder must count.

Kinds: ``drop`` (consecutive STRAIN frames never sent: a counter gap), ``unknown-burst`` (frames
with ids the DBC does not know), ``bad-dlc`` (an ACCEL frame of the wrong length) and
``counter-jump`` (the ACCEL counter skips counts while frames keep coming on time: a counter
reset by the codec's rules, since the time elapsed does not explain the skip; nothing is lost).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

FAULT_KINDS = ("drop", "unknown-burst", "bad-dlc", "counter-jump")
UNKNOWN_IDS = tuple(range(0x6F0, 0x700))  # not in rig.dbc


@dataclass(frozen=True)
class ScheduledFrame:
    """One frame of the plan; ``t_s`` is test time (0 = release)."""

    t_s: float
    arbitration_id: int
    data: bytes
    message: str  # DBC message name, "" for an injected unknown id
    fault: str = ""  # fault kind when this frame is (part of) an injected fault


@dataclass(frozen=True)
class InjectedFault:
    """Ground truth of one fault: what a recorder must count."""

    kind: str
    t_s: float
    message: str
    arbitration_id: int
    frames: int  # frames removed (drop) or added (unknown-burst, bad-dlc)
    expected_dropped: int  # counter gap the codec must count
    expected_unknown: int
    expected_bad_length: int
    detail: str
    expected_resets: int = 0  # counter resets the codec must count


def inject_faults(
    frames: list[ScheduledFrame],
    kinds: Sequence[str],
    post_s: float,
    db: Any,
    rng: np.random.Generator,
    *,
    drop_frames: int = 5,
    unknown_frames: int = 20,
    counter_jump: int = 17,
) -> tuple[list[ScheduledFrame], list[InjectedFault]]:
    """Apply faults at fixed fractions of the post-release window; returns the new plan (sorted)
    and the ground truth of every fault."""
    faults: list[InjectedFault] = []
    strain = db.get_message_by_name("STRAIN")
    accel = db.get_message_by_name("ACCEL")
    for kind in kinds:
        t_f = {"drop": 0.25, "unknown-burst": 0.45, "bad-dlc": 0.65, "counter-jump": 0.85}[
            kind
        ] * post_s
        if kind == "drop":
            idx = [i for i, f in enumerate(frames) if f.message == "STRAIN" and f.t_s >= t_f]
            gone = idx[: drop_frames]
            counters = [frames[i].data[6] for i in gone]
            t_first = frames[gone[0]].t_s if gone else t_f
            frames = [f for i, f in enumerate(frames) if i not in set(gone)]
            faults.append(InjectedFault(
                kind, t_first, "STRAIN", strain.frame_id, len(gone), len(gone), 0, 0,
                f"dropped {len(gone)} STRAIN frames, counters {counters}",
            ))  # fmt: skip
        elif kind == "unknown-burst":
            n = unknown_frames
            burst = [
                ScheduledFrame(
                    t_f + 50e-6 * i,
                    UNKNOWN_IDS[i % len(UNKNOWN_IDS)],
                    bytes(rng.integers(0, 256, 8).tolist()),
                    "",
                    kind,
                )
                for i in range(n)
            ]
            frames += burst
            faults.append(InjectedFault(
                kind, t_f, "", UNKNOWN_IDS[0], n, 0, n, 0,
                f"{n} frames with ids 0x{UNKNOWN_IDS[0]:03X}.. not in the DBC",
            ))  # fmt: skip
        elif kind == "bad-dlc":
            frames.append(ScheduledFrame(
                t_f + 1e-4, accel.frame_id, bytes([0x55] * 5), "ACCEL", kind
            ))  # fmt: skip
            faults.append(InjectedFault(
                kind, t_f + 1e-4, "ACCEL", accel.frame_id, 1, 0, 0, 1,
                f"one ACCEL frame with DLC 5 instead of {accel.length}",
            ))  # fmt: skip
        elif kind == "counter-jump":
            jump = counter_jump
            changed = 0
            for i, f in enumerate(frames):
                if f.message == "ACCEL" and f.t_s >= t_f and len(f.data) == accel.length:
                    d = bytearray(f.data)
                    d[6] = (d[6] + jump) % 256
                    frames[i] = ScheduledFrame(f.t_s, f.arbitration_id, bytes(d), f.message,
                                               f.fault)
                    changed += 1
            faults.append(InjectedFault(
                kind, t_f, "ACCEL", accel.frame_id, 0, 0, 0, 0,
                f"ACCEL counter skipped {jump} counts (advanced by {jump + 1}) at "
                f"t = {t_f:.3f} s "
                f"({changed} frames renumbered, none lost: a counter reset)",
                expected_resets=1,
            ))  # fmt: skip
    frames.sort(key=lambda f: f.t_s)
    return frames, faults

