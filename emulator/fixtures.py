"""Ready-made emulator set-ups for tests of the analysis on a rig that is not ours (issue 14).

:func:`foreign_rig` is the recording issue 14 describes: bridges wired the other way (strain
negative under load), the status edge 2.9 ms before the masses drop, quieter accelerometers
(0.15 m/s^2 rms), a worn propeller-shaft joint with lash and the rollers' stick-slip friction, on
rig ``seed`` (not the nominal one). Read its truth with
``RigEmulator(None, foreign_rig()).ground_truth()``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from emulator.plant import PlantParams
from emulator.rig import EmulatorConfig
from emulator.sensors import SensorParams

FOREIGN_SENSORS = dataclasses.replace(
    SensorParams(), bridge_sign=(-1.0, -1.0, -1.0), status_lead_s=2.9e-3,
    accel_noise_m_per_s2=0.15,
)  # fmt: skip
FOREIGN_PLANT = PlantParams(prop_joint_lash_deg=1.5)


def foreign_rig(experiment: str = "mass-release-2", seed: int = 3, **overrides: Any
                ) -> EmulatorConfig:
    """An :class:`EmulatorConfig` of the foreign rig; ``overrides`` replace config fields."""
    fields: dict[str, Any] = {"experiment": experiment, "seed": seed,
                              "sensor": FOREIGN_SENSORS, "plant": FOREIGN_PLANT}
    fields.update(overrides)
    return EmulatorConfig(**fields)
