"""The hidden truth of an emulated test: every parameter and derived figure a test may check.

:class:`EmulatorTruth` is what :meth:`emulator.rig.RigEmulator.ground_truth` returns and
``rigtwin emulate --truth-json FILE`` writes (:meth:`EmulatorTruth.to_dict`, plain JSON types).
Angles in rad unless the name says deg; twists in the sensors' convention (+ under the load).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from emulator.physics.rig import DEG, RigPhysics
from emulator.plant import EmulatedTest, Plant

TRUTH_FORMAT = "rigtwin-emulator-truth/1"


@dataclass(frozen=True)
class GaugeTruth:
    """One strain bridge: decoded mV = gain * twist(t - delay) + offset + noise."""

    channel: str  # twist channel: output_shaft, axle_left, axle_right
    signal: str  # DBC signal
    gain_mv_per_rad: float  # signed: negative for a bridge wired the other way
    offset_mv: float
    noise_mv: float
    delay_s: float


@dataclass(frozen=True)
class PlantTruth:
    """The rig's physics and the figures derived from it (independent of the sensors)."""

    seed: int
    physics: RigPhysics
    modes_hz: tuple[float, ...]  # undamped, clearances closed, rollers free (ascending)
    mean_load_torque_nm: float  # T_M per hub
    released_torque_nm: float  # T_L per hub in this test
    stiffness_nm_per_rad: dict[str, float]  # gauged shafts and the tyres' small-twist value
    lash_deg: dict[str, float]  # every clearance as an angle at its own shaft
    lash_at_ring_deg: float  # mesh + mean spline lash: what a static lash check at the ring sees
    static_twist_rad: dict[str, float]  # gauged twists before the release (full load)
    released_twist_rad: dict[str, float]  # after the release, at rest (T_M only, no friction)
    roller_friction_nm: float  # Coulomb torque per roller
    roller_stiction_nm: float
    impacts: int  # impacts in the simulated span
    #: per clearance, every stretch (open_t_s, close_t_s) its flanks were apart (plant time;
    #: close None: still open at the end): the flat stretches of the strain
    open_intervals_s: dict[str, tuple[tuple[float, float | None], ...]]
    first_impact_t_s: float | None  # plant time (0 = the drop)
    motion_stop_t_s: float | None  # the last roller to stick for good (None: still moving)


@dataclass(frozen=True)
class EmulatorTruth:
    experiment: str
    seed: int
    plant: PlantTruth
    gauges: tuple[GaugeTruth, ...]
    accel_noise_m_per_s2: float
    accel_delay_s: float
    status_edge_t_s: float  # test time of the RIG_STATUS magnet edge (always 0)
    drop_t_s: float  # test time at which the masses actually drop (the sensors' status_lead_s)
    release_t_ns: int | None = None  # epoch ns of the status edge, once streamed
    drop_t_ns: int | None = None  # epoch ns of the true drop, once streamed

    def gauge(self, channel: str) -> GaugeTruth:
        return next(g for g in self.gauges if g.channel == channel)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["format"] = TRUTH_FORMAT
        return _plain(d)


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def plant_truth(plant: Plant, test: EmulatedTest, t_end_s: float) -> PlantTruth:
    """Derived figures of ``plant`` for ``test`` simulated to ``t_end_s`` (plant time)."""
    p = plant.physics
    dl = plant.driveline
    _, traj = plant.trajectory(test, t_end_s)
    names = ("output_shaft", "axle_left", "axle_right")

    def twists(theta: np.ndarray) -> dict[str, float]:
        return {n: float(dl.g(dl.element(n).terms) @ theta) for n in names}

    lash = {}
    for c in dl.clearances:
        # as an angle of the coordinate with the largest coefficient (the ring for the mesh)
        coeff = max(abs(cf) for _, cf in c.terms.pairs)
        lash[c.name] = c.lash / coeff / DEG
    stuck = [e for e in traj.events if e.element.startswith("roller_") and e.after == 0]
    last_slide = [e for e in traj.events if e.element.startswith("roller_") and e.after != 0]
    stop = None
    if stuck and (not last_slide or max(e.t_s for e in stuck) > max(e.t_s for e in last_slide)):
        stop = max(e.t_s for e in stuck)
    opened: dict[str, list[tuple[float, float | None]]] = {c.name: [] for c in dl.clearances}
    for e in traj.events:
        if e.element not in opened:
            continue
        if e.before != 0 and e.after == 0:
            opened[e.element].append((e.t_s, None))
        elif e.before == 0 and e.after != 0 and opened[e.element]:
            t_open, _ = opened[e.element][-1]
            opened[e.element][-1] = (t_open, e.t_s)
    return PlantTruth(
        seed=plant.seed,
        physics=p,
        modes_hz=plant.modes_hz,
        mean_load_torque_nm=p.mean_load_torque_nm,
        released_torque_nm=plant.released_torque_nm(test),
        stiffness_nm_per_rad={"output_shaft": p.output_shaft_nm_per_rad,
                              "axle_left": p.axle_left_nm_per_rad,
                              "axle_right": p.axle_right_nm_per_rad,
                              "tyre": p.tyre_nm_per_rad},
        lash_deg=lash,
        lash_at_ring_deg=p.mesh_lash_deg + p.spline_lash_deg,
        static_twist_rad=twists(dl.equilibrium(plant.static_load_nm(test))),
        released_twist_rad=twists(dl.equilibrium(plant.mean_load_torque_nm)),
        roller_friction_nm=p.roller_friction_nm,
        roller_stiction_nm=p.roller_stiction_nm,
        impacts=len(traj.impacts),
        open_intervals_s={k: tuple(v) for k, v in opened.items()},
        first_impact_t_s=min((i.t_s for i in traj.impacts), default=None),
        motion_stop_t_s=stop,
    )
