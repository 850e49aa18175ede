"""The emulated rig's own physics: parameters (:class:`RigPhysics`), seeded "rigs", and the
11-coordinate driveline built from them.

Structure (grounded at the parking pawl; angles positive in the direction the masses pull)::

    ground =pawl= [0 trans_ring] -k_os- [1 os_flange] =joint= [2 prop_tube] -k_pr- [3 pinion]
                                                                                   || mesh
    [9 roller_L] ~tyre~ [7 hub_L] -k_axle_L- [5 axle_in_L] =spline= [4 diff]
    [10 roller_R] ~tyre~ [8 hub_R] -k_axle_R- [6 axle_in_R] =spline= [4 diff]

``=`` clearances (the propshaft joint only when it has lash), ``~`` stiffening tyres, the rollers
(one per side, each half of the vehicle's inertia at the tyre radius) with stick-slip friction.
Where the paper gives no value the number is a plausible one for a mid-size RWD car, except the
two tuned ones (tyre stiffness, hub inertia), solved so that the nominal rig has the paper's
1.44 Hz first mode and 17.1 Hz left axle mode, and the roller friction, sized so that 5 kg
releases die out within the third cycle (paper 6.2). Nothing here does I/O.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from daq.errors import ConfigError
from emulator.physics.driveline import (
    Clearance,
    Driveline,
    DryFriction,
    Spring,
    StiffeningSpring,
    Terms,
    chain_terms,
)

DEG = math.pi / 180.0

DOFS = ("trans_ring", "os_flange", "prop_tube", "pinion", "diff", "axle_in_left",
        "axle_in_right", "hub_left", "hub_right", "roller_left", "roller_right")  # fmt: skip


@dataclass(frozen=True)
class RigPhysics:
    """Every physical parameter of the emulated rig (SI; units in the names)."""

    # -- inertias
    trans_ring_kgm2: float = 0.015  # typical: AT output gear + parking gear, ~3 kg at r 0.07 m
    os_flange_kgm2: float = 0.003  # typical: rear end of the output shaft, flange, front yoke
    prop_tube_kgm2: float = 0.012  # typical: 75 mm tube ~1.2 m + both joints, lumped at the middle
    pinion_kgm2: float = 0.005  # typical: hypoid pinion, flange, rear yoke
    diff_kgm2: float = 0.070  # typical: ring gear + case + spiders (locked: in park)
    axle_inner_kgm2: float = 0.004  # typical: side gear + inner spline end of each half-shaft
    hub_kgm2: float = 0.3995  # tuned: left axle mode 17.1 Hz with the bar (paper 6.1)
    roller_kgm2: float = 72.5  # paper 6.1: 1500 kg at r_tyre = 0.311 m, half per side
    # -- stiffnesses
    pawl_n_per_m: float = 2.0e8  # paper 6.1
    pawl_radius_m: float = 0.0605  # paper 6.3: 3.6 deg = 3.8 mm at the ring gear circumference
    output_shaft_nm_per_rad: float = 4.2e4  # typical: 35 mm shaft ~0.27 m incl. splines
    prop_joint_nm_per_rad: float = 5.5e4  # typical: front half of the tube + front UJ
    prop_rear_nm_per_rad: float = 6.5e4  # typical: rear half + rear UJ
    mesh_n_per_m: float = 5.0e8  # paper 6.1: gear mesh stiffness
    ring_radius_m: float = 0.105  # typical: hypoid ring mean pitch radius
    final_drive_ratio: float = 3.45  # paper 5.1
    spline_nm_per_rad: float = 3.0e5  # typical: 30-tooth side-gear spline in contact
    axle_left_nm_per_rad: float = 1.20e4  # typical: 30 mm x 0.55 m steel half-shaft (GJ/L)
    axle_right_nm_per_rad: float = 1.30e4  # typical: the shorter right half-shaft
    tyre_nm_per_rad: float = 1.3834e4  # tuned: first mode 1.44 Hz (paper 6.1), small twists
    tyre_knee_rad: float = 4.0e-3  # typical: sidewall stiffens past ~0.25 deg of wind-up
    tyre_stiffening: float = 1.6  # typical: stiffness ratio beyond the knee
    # -- clearances (the paper measured 1.1 deg at the ring including splines: here the mesh
    # has less and each axle spline adds its own, so a path has more than the twin's 1.1 deg)
    pawl_lash_m: float = 3.8e-3  # paper 6.3
    mesh_lash_deg: float = 0.8  # at the ring (paper 6.3 total 1.1 deg, part of it here)
    spline_lash_deg: float = 0.45  # per axle spline, at the axle
    prop_joint_lash_deg: float = 0.0  # worn propshaft joint (issue 14 fixture); 0: none
    # -- damping
    shaft_nms_per_rad: float = 1.0  # paper 6.2: small viscous damping in the shafts
    tyre_nms_per_rad: float = 22.0  # paper 6.2: gives the axle modes about 5 %
    roller_nms_per_rad: float = 60.0  # tuned: bearings + drag, ~4.6 % on the first mode (small
    # amplitudes: the friction adds the rest; hand rocking recedes to single-sided in ~3 s)
    contact_damping_ratio: float = 0.1  # of each contact's critical damping (never pulls)
    # -- dry friction at each roller (rolling resistance + bearings; paper 6.2: the damping
    # rises per cycle and a 5 kg release is motionless by the end of the 3rd cycle)
    roller_friction_nm: float = 1.0  # tuned: 5 kg motionless within 3 cycles (paper 6.2)
    roller_stiction_nm: float = 1.3  # typical: static about 1.3 x kinetic
    # -- load (the status message reports the arm; the masses come from the test plan)
    arm_length_m: float = 0.60  # typical: magnets 0.6 m from the hub axis
    magnet_mass_kg: float = 3.0  # typical: pair of holding magnets + plate, per side
    bar_mass_kg: float = 4.5  # typical: 0.66 m steel bar per side
    bar_length_m: float = 0.66  # overhangs the hub on one side
    g_m_per_s2: float = 9.81
    pinion_accel_radius_m: float = 0.040  # pinion-nose accelerometer mounting radius

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"rig physics: {f.name} must be finite and >= 0, got {v}")
        if self.roller_stiction_nm < self.roller_friction_nm:
            raise ConfigError("rig physics: roller_stiction_nm must be >= roller_friction_nm")

    # -- derived --------------------------------------------------------------------------
    @property
    def pinion_radius_m(self) -> float:
        return self.ring_radius_m / self.final_drive_ratio

    @property
    def bar_kgm2(self) -> float:
        """Bar (a rod hinged at one end) plus the magnets at the arm, per hub."""
        return (self.magnet_mass_kg * self.arm_length_m**2
                + self.bar_mass_kg * self.bar_length_m**2 / 3.0)  # fmt: skip

    @property
    def mean_load_torque_nm(self) -> float:
        """T_M per hub: magnets at the arm plus the bar's own moment (centre at half length)."""
        return self.g_m_per_s2 * (self.magnet_mass_kg * self.arm_length_m
                                  + self.bar_mass_kg * 0.5 * self.bar_length_m)  # fmt: skip

    def released_torque_nm(self, mass_kg: float) -> float:
        return mass_kg * self.g_m_per_s2 * self.arm_length_m


#: relative spread (1 sigma, clipped at 2.5 sigma) of each parameter group between rigs
SPREAD = {"_kgm2": 0.03, "_nm_per_rad": 0.05, "_n_per_m": 0.05, "lash": 0.10,
          "friction": 0.15, "stiction": 0.15, "knee": 0.10, "stiffening": 0.05,
          "_nms_per_rad": 0.10}  # fmt: skip


def varied(seed: int, base: RigPhysics | None = None) -> RigPhysics:
    """Rig number ``seed``: seed 0 is the nominal rig, others a seeded spread around it."""
    base = base or RigPhysics()
    if seed == 0:
        return base
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x71A7]))
    changes = {}
    for f in dataclasses.fields(base):
        sigma = next((s for key, s in SPREAD.items() if key in f.name), None)
        if sigma is None or f.name == "roller_kgm2":  # the vehicle mass is the rig's setting
            continue
        z = float(np.clip(rng.standard_normal(), -2.5, 2.5))
        changes[f.name] = getattr(base, f.name) * (1.0 + sigma * z)
    if changes["roller_stiction_nm"] < changes["roller_friction_nm"]:
        changes["roller_stiction_nm"] = changes["roller_friction_nm"]
    return dataclasses.replace(base, **changes)


def _contact_damping(k: float, j_kgm2: float, coeff: float, zeta: float) -> float:
    """zeta of the critical damping of a contact of stiffness k on inertia j seen through coeff."""
    return 2.0 * zeta * math.sqrt(k * j_kgm2 / coeff**2)


def build_driveline(p: RigPhysics, with_bar: bool = True) -> Driveline:
    """The 11-coordinate rig network of the module docstring."""
    d = {name: i for i, name in enumerate(DOFS)}
    hub = p.hub_kgm2 + (p.bar_kgm2 if with_bar else 0.0)
    inertia = (p.trans_ring_kgm2, p.os_flange_kgm2, p.prop_tube_kgm2, p.pinion_kgm2,
               p.diff_kgm2, p.axle_inner_kgm2, p.axle_inner_kgm2, hub, hub,
               p.roller_kgm2, p.roller_kgm2)  # fmt: skip
    c_sh = p.shaft_nms_per_rad
    springs = [
        Spring("output_shaft", chain_terms(d["trans_ring"], d["os_flange"]),
               p.output_shaft_nm_per_rad, c_sh),
        Spring("prop_rear", chain_terms(d["prop_tube"], d["pinion"]), p.prop_rear_nm_per_rad,
               c_sh),
        Spring("axle_left", chain_terms(d["axle_in_left"], d["hub_left"]),
               p.axle_left_nm_per_rad, c_sh),
        Spring("axle_right", chain_terms(d["axle_in_right"], d["hub_right"]),
               p.axle_right_nm_per_rad, c_sh),
    ]  # fmt: skip
    zeta = p.contact_damping_ratio
    r_p, r_r = p.pinion_radius_m, p.ring_radius_m
    clearances = [
        # the load pushes the ring gear against the pawl: x = r theta_0 > 0
        Clearance("parking_pawl", Terms(((d["trans_ring"], p.pawl_radius_m),)),
                  p.pawl_n_per_m, p.pawl_lash_m,
                  _contact_damping(p.pawl_n_per_m, p.trans_ring_kgm2, p.pawl_radius_m, zeta)),
        # the ring drives the pinion back: x = r_ring theta_diff - r_pinion theta_pinion > 0
        Clearance("final_drive", Terms(((d["diff"], r_r), (d["pinion"], -r_p))),
                  p.mesh_n_per_m, r_r * p.mesh_lash_deg * DEG,
                  _contact_damping(p.mesh_n_per_m, p.pinion_kgm2, r_p, zeta)),
    ]  # fmt: skip
    for side in ("left", "right"):
        clearances.append(Clearance(
            f"spline_{side}", chain_terms(d["diff"], d[f"axle_in_{side}"], to_m=0.015),
            p.spline_nm_per_rad, p.spline_lash_deg * DEG,
            _contact_damping(p.spline_nm_per_rad, p.axle_inner_kgm2, 1.0, zeta)))
    joint = chain_terms(d["os_flange"], d["prop_tube"], to_m=0.03)
    if p.prop_joint_lash_deg > 0:
        clearances.append(Clearance(
            "prop_joint", joint, p.prop_joint_nm_per_rad, p.prop_joint_lash_deg * DEG,
            _contact_damping(p.prop_joint_nm_per_rad, p.os_flange_kgm2, 1.0, zeta)))
    else:
        springs.append(Spring("prop_joint", joint, p.prop_joint_nm_per_rad, c_sh))
    tyres = tuple(
        StiffeningSpring(f"tyre_{side}", chain_terms(d[f"roller_{side}"], d[f"hub_{side}"]),
                         p.tyre_nm_per_rad, p.tyre_knee_rad, p.tyre_stiffening,
                         p.tyre_nms_per_rad)
        for side in ("left", "right")
    )  # fmt: skip
    friction = tuple(
        DryFriction(f"roller_{side}", d[f"roller_{side}"], p.roller_friction_nm,
                    p.roller_stiction_nm)
        for side in ("left", "right")
    )  # fmt: skip
    return Driveline(
        DOFS, inertia, tuple(springs), tuple(clearances), tyres, friction,
        ground_damping=((d["roller_left"], p.roller_nms_per_rad),
                        (d["roller_right"], p.roller_nms_per_rad)),
        load_dofs=(d["hub_left"], d["hub_right"]),
    )  # fmt: skip
