"""The rig's tests as the operator runs them: names, masses, rocking, durations (paper section 6).

One table, :data:`RIG_TESTS`, read by the twin's experiment builders
(:mod:`twin.experiments.registry`) and by the emulator's plant (:mod:`emulator.plant`), so both
run the same test plan. What a model makes of a test (loads, equilibrium, first mode) is the
builders' business. This module imports nothing but the standard library: the emulator reads it
at start-up, where the solvers' scipy import would cost seconds inside the test VM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from twin.errors import ExperimentError


@dataclass(frozen=True)
class RigTest:
    """One free-vibration test of the rig.

    Attributes
    ----------
    mass_left_kg, mass_right_kg : masses hung on the bars and released at t = 0
    rock_cycles : hand rocking cycles before t = 0 (0: a mass release, no rocking)
    hand_torque_per_mean_load : the nominal hand torque at each hub as a multiple of the mean
        load torque T_M (:meth:`hand_torque_nm`)
    duration_s : default simulated span after t = 0
    """

    name: str
    description: str
    mass_left_kg: float = 0.0
    mass_right_kg: float = 0.0
    rock_cycles: int = 0
    hand_torque_per_mean_load: float = 0.0
    duration_s: float = 3.0

    def __post_init__(self) -> None:
        values = (self.mass_left_kg, self.mass_right_kg, self.hand_torque_per_mean_load,
                  self.duration_s)
        if not all(math.isfinite(v) and v >= 0 for v in values) or self.duration_s == 0:
            raise ExperimentError(f"test {self.name!r}: masses, hand torque and duration must "
                                  "be finite and >= 0 (duration > 0)")
        if self.rock_cycles < 0:
            raise ExperimentError(f"test {self.name!r}: rock_cycles must be >= 0")

    @property
    def rocking(self) -> bool:
        return self.rock_cycles > 0

    def hand_torque_nm(self, mean_load_torque_nm: float) -> float:
        """The nominal hand torque at each hub; T_M below 1 N m counts as 1 N m (a bare rig)."""
        return self.hand_torque_per_mean_load * max(mean_load_torque_nm, 1.0)


#: Every rig test, in the paper's order. The driving events (``at-clunk``) have no such plan:
#: see :data:`twin.experiments.registry.DRIVING_EXPERIMENTS`.
RIG_TESTS: dict[str, RigTest] = {t.name: t for t in (
    RigTest("mass-release-1", "5 kg per side released: no clunk", 5.0, 5.0),
    RigTest("mass-release-2", "20 kg per side released: clunk", 20.0, 20.0),
    RigTest("rocking",
            "bars rocked by hand 3 cycles, then free: double- then single-sided impacts",
            rock_cycles=3, hand_torque_per_mean_load=3.0, duration_s=6.0),
)}


def rig_test(name: str) -> RigTest:
    """The registered test ``name``; an unknown name is an ExperimentError listing the known."""
    try:
        return RIG_TESTS[name]
    except KeyError:
        raise ExperimentError(
            f"unknown experiment {name!r}; known: {', '.join(RIG_TESTS)}"
        ) from None
