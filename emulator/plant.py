"""The emulator's physical plant: a rig of its own, not the twin.

The plant is :mod:`emulator.physics` (its own 11-coordinate lumping, parameters and integrator;
no import of the twin's model builder, parameter files or solvers): axle splines as compliant
clearances, an optional propeller-shaft joint lash, stiffening tyres, one roller per side with
Coulomb friction and stiction, the parking-pawl and final-drive lashes. ``Plant.hidden(seed)``
is rig number ``seed`` (0: the nominal rig, :class:`~emulator.physics.rig.RigPhysics`
defaults), integrated exactly per regime (:mod:`emulator.physics.stepper`).

Experiments (:data:`EXPERIMENTS`) are the twin's test plan,
:data:`twin.experiments.definitions.RIG_TESTS`, as the emulated operator runs it:
    ``mass-release-1``  5 kg per side released at t = 0 (no clunk expected)
    ``mass-release-2``  20 kg per side released at t = 0 (clunk: lash crossings)
    ``rocking``         no masses; the bars are rocked by hand (sinusoidal torque at both hubs)
                        for 3 cycles ending at t = 0, then the driveline is free; the hand's
                        torque and rate are the plant's own (:data:`ROCK_HAND_TORQUE_NM`)

Time ``t_s`` is plant time: 0 is the instant the masses drop (or, for rocking, hands off); the
emulator may put the status message's magnet edge elsewhere. Before any excitation the driveline
sits in static equilibrium under the full load with every lash taken up on the loaded flank and
the rollers where the tyres carry nothing. Outputs are in the sensors' convention: twists read
positive under the mass load, accelerations positive against it (as the twin's channels).
Nothing here does I/O.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from daq.errors import ConfigError
from emulator.physics.driveline import Driveline
from emulator.physics.rig import RigPhysics, build_driveline, varied
from emulator.physics.stepper import Impact, Phase, Stepper, Trajectory
from twin.experiments.definitions import RIG_TESTS, RigTest

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

CHUNK_S = 0.5  # the released phase is integrated to a whole number of chunks
TEST_STATE_ARMED = 2
TEST_STATE_RELEASED = 3
TEST_STATE_ROCKING = 4

__all__ = ["EXPERIMENTS", "EmulatedTest", "Impact", "Plant", "PlantOutput", "PlantParams",
           "RigPhysics", "get_experiment"]


@dataclass(frozen=True)
class EmulatedTest:
    """What happens on the rig in one test (the operator's side, not the plant's parameters)."""

    name: str
    mass_left_kg: float
    mass_right_kg: float
    rocking_torque_nm: float = 0.0
    rocking_frequency_hz: float = 1.2
    rocking_cycles: int = 0
    description: str = ""

    def __post_init__(self) -> None:
        for name in ("mass_left_kg", "mass_right_kg", "rocking_torque_nm",
                     "rocking_frequency_hz"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"experiment {self.name!r}: {name} must be finite")
        if self.mass_left_kg < 0 or self.mass_right_kg < 0:
            raise ConfigError(f"experiment {self.name!r}: masses must be >= 0 kg")
        if self.rocking_cycles < 0 or self.rocking_frequency_hz <= 0:
            raise ConfigError(f"experiment {self.name!r}: bad rocking cycles/frequency")

    @property
    def rocking_duration_s(self) -> float:
        return self.rocking_cycles / self.rocking_frequency_hz

    @property
    def state_before_release(self) -> int:
        return TEST_STATE_ROCKING if self.rocking_cycles else TEST_STATE_ARMED


# What the emulated operator's hand does instead of the test plan: it rocks smoothly (a sine,
# where the plan has alternating pushes) at a steady 1.2 Hz (the plan: the first mode, 1.44 Hz on
# the nominal rig) with 75 N m (the plan: 3 x T_M = 91 N m). A hidden perturbation of the plan,
# as the plant is not the twin: the twin's rocking fit must not be handed the truth.
ROCK_HAND_TORQUE_NM = 75.0
ROCK_FREQUENCY_HZ = 1.2


def _emulated(test: RigTest) -> EmulatedTest:
    return EmulatedTest(
        test.name, test.mass_left_kg, test.mass_right_kg,
        rocking_torque_nm=ROCK_HAND_TORQUE_NM if test.rocking else 0.0,
        rocking_frequency_hz=ROCK_FREQUENCY_HZ, rocking_cycles=test.rock_cycles,
        description=test.description,
    )


# The emulator's experiments: the twin's test plan (names, masses, cycles), one registry.
EXPERIMENTS: dict[str, EmulatedTest] = {n: _emulated(t) for n, t in RIG_TESTS.items()}


def get_experiment(name: str) -> EmulatedTest:
    try:
        return EXPERIMENTS[name]
    except KeyError:
        known = ", ".join(sorted(EXPERIMENTS))
        raise ConfigError(f"unknown experiment {name!r}; known: {known}") from None


@dataclass(frozen=True)
class PlantParams:
    """Which rig and how it is integrated. ``physics`` replaces the seeded rig entirely; the
    overrides apply on top of the seeded (or given) rig, for fixtures."""

    physics: RigPhysics | None = None
    prop_joint_lash_deg: float | None = None  # None: the rig's own (nominal 0: no joint lash)
    friction_scale: float = 1.0  # multiplies the roller friction and stiction
    step_s: float = 1e-4
    depth: int = 12

    def __post_init__(self) -> None:
        if not (math.isfinite(self.friction_scale) and self.friction_scale >= 0):
            raise ConfigError(f"plant: friction_scale must be >= 0, got {self.friction_scale}")
        lash = self.prop_joint_lash_deg
        if lash is not None and not (math.isfinite(lash) and 0 <= lash <= 10):
            raise ConfigError(f"plant: prop_joint_lash_deg must be in 0..10, got {lash}")

    def rig(self, seed: int) -> RigPhysics:
        p = self.physics or varied(seed)
        changes: dict[str, float] = {}
        if self.prop_joint_lash_deg is not None:
            changes["prop_joint_lash_deg"] = self.prop_joint_lash_deg
        if self.friction_scale != 1.0:
            changes["roller_friction_nm"] = p.roller_friction_nm * self.friction_scale
            changes["roller_stiction_nm"] = p.roller_stiction_nm * self.friction_scale
        return dataclasses.replace(p, **changes) if changes else p


@dataclass(frozen=True)
class PlantOutput:
    """Plant response on a time grid; every array has time on its last axis, n samples."""

    t_s: FloatArray  # (n,)
    theta_rad: FloatArray  # (n_dof, n) plant coordinates (positive: the masses' direction)
    omega_rad_per_s: FloatArray  # (n_dof, n)
    twist_axle_left_rad: FloatArray  # (n,) across the axle shaft (the gauge), + under load
    twist_axle_right_rad: FloatArray
    twist_output_shaft_rad: FloatArray
    bar_left_accel_m_per_s2: FloatArray  # tangential at the bar end (arm), + against the load
    bar_right_accel_m_per_s2: FloatArray
    pinion_tangential_accel_m_per_s2: FloatArray
    gaps_m: FloatArray  # (n_clearance, n) contact displacement of each clearance, in metres
    magnet_left: BoolArray  # (n,) True = holding
    magnet_right: BoolArray
    impacts: tuple[Impact, ...] = ()  # every impact of the whole simulated span


class Plant:
    """A rig driven through an :class:`EmulatedTest`.

    Parameters
    ----------
    physics : the rig's parameters (default: the nominal rig).
    params : integration settings (its ``physics``/overrides are applied by :meth:`hidden`).
    """

    def __init__(self, physics: RigPhysics | None = None,
                 params: PlantParams | None = None, seed: int = 0) -> None:
        self.physics = physics or RigPhysics()
        self.params = params or PlantParams()
        self.seed = seed
        self.driveline: Driveline = build_driveline(self.physics, with_bar=True)
        self.arm_length_m = self.physics.arm_length_m
        self.mean_load_torque_nm = self.physics.mean_load_torque_nm
        self.g_m_per_s2 = self.physics.g_m_per_s2
        #: the masses pull in the sensors' negative direction (see the module docstring)
        self.sign = -1.0
        self._cache: dict[EmulatedTest, tuple[Stepper, Trajectory]] = {}

    @classmethod
    def hidden(cls, seed: int, params: PlantParams | None = None) -> Plant:
        """Rig number ``seed`` (0: nominal) with the overrides of ``params``."""
        params = params or PlantParams()
        return cls(params.rig(seed), params, seed)

    @property
    def clearance_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.driveline.clearances)

    # -- loads ----------------------------------------------------------------------------
    def released_torque_nm(self, test: EmulatedTest) -> float:
        """T_L per side (mean of both sides; the emulator uses equal masses per side)."""
        return self.physics.released_torque_nm(0.5 * (test.mass_left_kg + test.mass_right_kg))

    def static_load_nm(self, test: EmulatedTest) -> float:
        """Hub torque before any excitation (plant coordinates: positive)."""
        return self.mean_load_torque_nm + self.released_torque_nm(test)

    def _phases(self, test: EmulatedTest, t_end_s: float) -> list[Phase]:
        phases = []
        t_m = self.mean_load_torque_nm
        if test.rocking_cycles:
            w = 2.0 * math.pi * test.rocking_frequency_hz
            phases.append(Phase(-test.rocking_duration_s, 0.0, self.static_load_nm(test),
                                test.rocking_torque_nm, w))
        phases.append(Phase(0.0, t_end_s, t_m))
        return phases

    # -- simulation -----------------------------------------------------------------------
    def trajectory(self, test: EmulatedTest, t_end_s: float) -> tuple[Stepper, Trajectory]:
        """The test integrated to at least ``t_end_s`` (cached; whole chunks, so the result
        does not depend on how far the first caller asked for)."""
        hit = self._cache.get(test)
        if hit is not None and hit[1].t_s[-1] >= t_end_s:
            return hit
        end = CHUNK_S * max(1, math.ceil(t_end_s / CHUNK_S - 1e-9))
        dl = self.driveline
        theta0 = dl.equilibrium(self.static_load_nm(test))
        z0 = np.concatenate((theta0, np.zeros(dl.n_dof), (0.0, 1.0, 1.0)))
        stepper = Stepper(dl, self.params.step_s, self.params.depth)
        traj = stepper.run(self._phases(test, end), z0, dl.contact_regime())
        self._cache[test] = (stepper, traj)
        return stepper, traj

    def simulate(self, test: EmulatedTest, t_s: Sequence[float] | FloatArray) -> PlantOutput:
        """Plant response at plant times ``t_s`` (n,), sorted or not (rest before the start)."""
        t = np.asarray(t_s, dtype=float)
        if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)):
            raise ConfigError("simulate: t_s must be a non-empty 1-D array of finite times")
        stepper, traj = self.trajectory(test, max(float(t.max()), 0.0) + 1e-6)
        z, acc = stepper.sample(traj, t)
        dl = self.driveline
        n = dl.n_dof
        theta, omega = z[:n], z[n: 2 * n]
        d = dl.dof

        def across(element: str) -> FloatArray:
            return np.asarray(dl.g(dl.element(element).terms) @ theta)

        gaps = np.array([(dl.g(c.terms) @ theta) * c.terms.to_m for c in dl.clearances])
        holding = t < 0.0
        arm = self.arm_length_m
        return PlantOutput(
            t_s=t,
            theta_rad=theta,
            omega_rad_per_s=omega,
            twist_axle_left_rad=across("axle_left"),
            twist_axle_right_rad=across("axle_right"),
            twist_output_shaft_rad=across("output_shaft"),
            bar_left_accel_m_per_s2=-arm * acc[d("hub_left")],
            bar_right_accel_m_per_s2=-arm * acc[d("hub_right")],
            pinion_tangential_accel_m_per_s2=-self.physics.pinion_accel_radius_m
            * acc[d("pinion")],
            gaps_m=gaps.reshape(len(dl.clearances), len(t)),
            magnet_left=holding.copy(),
            magnet_right=holding.copy(),
            impacts=tuple(traj.impacts),
        )

    def first_mode_hz(self) -> float:
        """Lowest natural frequency (Hz) with every clearance closed and the rollers free."""
        return float(self.driveline.natural_frequencies_hz()[0])

    @cached_property
    def modes_hz(self) -> tuple[float, ...]:
        return tuple(float(f) for f in self.driveline.natural_frequencies_hz())
