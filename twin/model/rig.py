"""The 10-DOF torsional model of the rig in park, grounded at the parking pawl (paper fig. 17).

Coordinates (index name), all rotations in rad about each part's own axis::

                 pawl (clearance, 2e8 N/m at r = 60.5 mm, lash 3.8 mm)
    ground -//-[ 0 trans_ring_gear ]--k_os--[ 1 output_shaft ]--k_pf--[ 2 propshaft_mid ]--k_pr--+
                                                                                                |
                                                        final drive mesh (clearance,            |
                                                        5e8 N/m, lash 1.1 deg at the ring)      |
                                   [ 4 fd_ring ] =============================== [ 3 fd_pinion ]
                                  /             \\
                          k_axle_L               k_axle_R
                                /                 \\
              [ 5 hub_left + bar ]               [ 7 hub_right + bar ]      <- loads -(T_M + T_L)
                      |  k_tyre, c_tyre                  |  k_tyre, c_tyre
              [ 6 tyre_left ]                    [ 8 tyre_right ]          <- inertial damping
                      \\ roller contact                 / roller contact
                       +------- [ 9 flywheel ] --------+   (stands in for the 1500 kg vehicle)

The left and right locomotive wheels sit on one stiff shaft, so the flywheel set is one coordinate.
With ``stiffness.flywheel_shaft_nm_per_rad`` in the file the set is split: ``flywheel`` carries
the left tyre, a coordinate ``flywheel_right`` (index 10) the right one, each with half the
inertia, joined by that shaft (a soft one: rollers that turn independently, two first modes).
Gear and roller contacts use the paper's non-reversing convention (eq. 14: reversal of rotation is
irrelevant to the vibration), so every rigid-body ratio is positive.

Sign convention. The hanging masses load the hubs with ``-(T_M + T_L)`` (the paper's torque
vector), i.e. in the negative theta direction; ``System.load.torque_sign`` is -1. The
clearance coefficients are signed so that this load drives both contact displacements positive:
**side +1 of ``parking_pawl`` and ``final_drive`` is the flank loaded by the masses**, side -1 the
flank reached after a reversal (``x = -r_pawl theta_0`` and ``x = r_pinion theta_3 - r_ring
theta_4``). The twist channels are signed to read positive under the mass load:
``twist_output_shaft = theta_0 - theta_1``, ``twist_axle_left = theta_4 - theta_5``,
``twist_axle_right = theta_4 - theta_7``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from twin.errors import ModelError
from twin.model.elements import (
    Assembler,
    ClearanceElement,
    Element,
    FrictionElement,
    Inertia,
    InertialDamper,
    LinearContact,
    ShaftDamper,
    ShaftSpring,
    gear_mesh,
    grounded_contact,
)
from twin.model.paramfile import (
    DEFAULT_RIG_PARAMS,
    RigParams,
    check_assembled,
    load_validated,
    params_from_mapping,
)
from twin.model.system import Channel, RigLoad, System

RIG_DOFS: tuple[str, ...] = (
    "trans_ring_gear",
    "output_shaft",
    "propshaft_mid",
    "fd_pinion",
    "fd_ring",
    "hub_left",
    "tyre_left",
    "hub_right",
    "tyre_right",
    "flywheel",
)

# Mode naming (twin.model.modal): the group holding most of a mode's kinetic energy names it; two
# groups sharing it name it as a pair, in phase or anti-phase.
RIG_MODE_GROUPS: dict[str, tuple[int, ...]] = {
    "transmission": (0,),
    "output shaft": (1,),
    "propshaft": (2,),
    "final drive pinion": (3,),
    "final drive ring": (4,),
    "axle left": (5,),
    "tyre left": (6,),
    "axle right": (7,),
    "tyre right": (8,),
    "shuffle": (9,),
}
SPLIT_FLYWHEEL_DOF = "flywheel_right"
RIG_MODE_PAIRS: dict[str, tuple[str, str]] = {
    "axles": ("axle left", "axle right"),
    "tyres": ("tyre left", "tyre right"),
}


def build_rig(params: RigParams, *, with_bar: bool = True) -> System:
    """Assemble the grounded-at-parking-pawl rig model.

    Parameters
    ----------
    params : the rig parameters (see ``twin/model/params/rig.toml``).
    with_bar : carry the torsion bar + electromagnet inertia on the hubs (and their mean load).

    Returns
    -------
    System with 10 coordinates (``RIG_DOFS``; 11 with a flywheel shaft, see the module doc),
    clearances ``parking_pawl`` and ``final_drive`` (in that order) and channels
    ``twist_axle_left``, ``twist_axle_right``, ``twist_output_shaft``.
    The parameter file's optional sections (``params.options``) add, after those two, a
    clearance per ``[[extra_clearance]]`` (the named shaft's spring gets a dead zone, or, with the
    clearance's own stiffness and inertia, a coordinate of that name is added after the others
    between the clearance and the shaft spring and the shaft's channel starts there; x in rad
    at a 1 m reference radius), ``tyre_stiffening_left/right`` (stiffness kinks, not impacts) and
    the ``[[friction]]`` elements.
    """
    p = params
    k_fly = p.stiffness_flywheel_shaft_nm_per_rad
    dofs = RIG_DOFS if k_fly is None else (*RIG_DOFS, SPLIT_FLYWHEEL_DOF)
    parts = tuple(spec for spec in p.options.extra_clearances if spec.has_part)
    for k_spec, spec in enumerate(p.options.extra_clearances):
        if spec.has_part and spec.name in dofs:
            raise ModelError(f"extra_clearance[{k_spec}].name {spec.name!r} is already a "
                             "coordinate of the rig: a clearance with its own part names a new "
                             "one")
        if spec.has_part:
            dofs = (*dofs, spec.name)
    d = {name: k for k, name in enumerate(dofs)}
    fly_right = "flywheel" if k_fly is None else SPLIT_FLYWHEEL_DOF
    fly_j = p.inertia_flywheel_kgm2 if k_fly is None else 0.5 * p.inertia_flywheel_kgm2
    bar_j = p.inertia_torsion_bar_kgm2 if with_bar else 0.0
    asm = Assembler(dofs)
    asm.add(
        Inertia(d["trans_ring_gear"], p.inertia_trans_ring_gear_kgm2),
        Inertia(d["output_shaft"], p.inertia_output_shaft_kgm2),
        Inertia(d["propshaft_mid"], p.inertia_propshaft_mid_kgm2),
        Inertia(d["fd_pinion"], p.inertia_fd_pinion_kgm2),
        Inertia(d["fd_ring"], p.inertia_fd_ring_kgm2),
        Inertia(d["hub_left"], p.hub_kgm2("left") + bar_j),
        Inertia(d["hub_right"], p.hub_kgm2("right") + bar_j),
        Inertia(d["tyre_left"], p.inertia_tyre_kgm2),
        Inertia(d["tyre_right"], p.inertia_tyre_kgm2),
        Inertia(d["flywheel"], fly_j),
    )
    if k_fly is not None:
        asm.add(Inertia(d[fly_right], fly_j), ShaftSpring(d["flywheel"], d[fly_right], k_fly))
    shafts = {
        "output_shaft": ("trans_ring_gear", "output_shaft", p.stiffness_output_shaft_nm_per_rad,
                         p.damping_output_shaft_nms_per_rad),
        "propshaft_front": ("output_shaft", "propshaft_mid",
                            p.stiffness_propshaft_front_nm_per_rad,
                            p.damping_propshaft_nms_per_rad),
        "propshaft_rear": ("propshaft_mid", "fd_pinion", p.stiffness_propshaft_rear_nm_per_rad,
                           p.damping_propshaft_nms_per_rad),
        "axle_left": ("fd_ring", "hub_left", p.stiffness_axle_left_nm_per_rad,
                      p.damping_axle_nms_per_rad),
        "axle_right": ("fd_ring", "hub_right", p.stiffness_axle_right_nm_per_rad,
                       p.damping_axle_nms_per_rad),
        "tyre_left": ("hub_left", "tyre_left", p.stiffness_tyre_nm_per_rad,
                      p.damping_tyre_nms_per_rad),
        "tyre_right": ("hub_right", "tyre_right", p.stiffness_tyre_nm_per_rad,
                       p.damping_tyre_nms_per_rad),
    }  # fmt: skip
    opts = p.options
    lashed = {}
    later: list[Element] = []  # after the pawl and the final drive, which keep indices 0, 1
    for k_spec, spec in enumerate(opts.extra_clearances):
        if spec.shaft not in shafts or spec.shaft in lashed:
            why = "already has a clearance" if spec.shaft in lashed else (
                f"is not one of {', '.join(shafts)}")
            raise ModelError(f"extra_clearance[{k_spec}].shaft {spec.shaft!r} {why}")
        lashed[spec.shaft] = spec
    gauged = {}  # shaft -> its elastic part's first coordinate, where a clearance has a part
    for shaft, (a, b, k, c) in shafts.items():
        lash = lashed.get(shaft)
        if lash is None:
            asm.add(ShaftDamper(d[a], d[b], c), ShaftSpring(d[a], d[b], k))
        elif lash.stiffness_nm_per_rad is not None and lash.inertia_kgm2 is not None:
            # a -lash, contact k_c- [part] -shaft k, c- b: the gauge sees the shaft alone
            m = d[lash.name]
            gauged[shaft] = lash.name
            asm.add(Inertia(m, lash.inertia_kgm2), ShaftDamper(m, d[b], c),
                    ShaftSpring(m, d[b], k))
            later.append(ClearanceElement(
                lash.name, LinearContact((d[a], m), (1.0, -1.0), lash.stiffness_nm_per_rad),
                math.radians(lash.lash_deg)))
        else:  # spline lash in series with the shaft: a dead-zone spring (x in rad at 1 m)
            asm.add(ShaftDamper(d[a], d[b], c))
            later.append(ClearanceElement(
                lash.name, LinearContact((d[a], d[b]), (1.0, -1.0), k),
                math.radians(lash.lash_deg)))
    if opts.tyre_stiffening is not None:
        st = opts.tyre_stiffening
        for side in ("left", "right"):
            a, b = shafts[f"tyre_{side}"][:2]
            later.append(ClearanceElement(
                f"tyre_stiffening_{side}",
                LinearContact((d[a], d[b]), (1.0, -1.0), st.extra_stiffness_nm_per_rad),
                2.0 * st.breakpoint_rad, counts_impacts=False))
    for k_spec, fr in enumerate(opts.frictions):
        for key, coord in (("coordinate", fr.coordinate), ("relative_to", fr.relative_to)):
            if coord is not None and coord not in d:
                raise ModelError(f"friction[{k_spec}].{key} {coord!r} is not a coordinate of "
                                 f"the rig ({', '.join(dofs)})")
        later.append(FrictionElement(fr.name, d[fr.coordinate],
                                None if fr.relative_to is None else d[fr.relative_to],
                                fr.torque_nm, fr.stiction_torque_nm))
    for tyre, fly in (("tyre_left", "flywheel"), ("tyre_right", fly_right)):
        asm.add(
            gear_mesh(
                d[tyre],
                d[fly],
                p.geometry_tyre_radius_m,
                p.geometry_flywheel_radius_m,
                p.stiffness_tyre_roller_n_per_m,
                damping_ns_per_m=p.damping_tyre_roller_ns_per_m,
            ),
            InertialDamper(d[tyre], p.damping_tyre_inertial_each_nms_per_rad),
        )
    asm.add(
        ClearanceElement(
            "parking_pawl",
            grounded_contact(
                d["trans_ring_gear"],
                p.geometry_parking_pawl_radius_m,
                p.stiffness_parking_pawl_n_per_m,
                sign=-1.0,
                damping_ns_per_m=p.damping_parking_pawl_contact_ns_per_m,
            ),
            p.clearance_parking_pawl_lash_m,
        ),
        ClearanceElement(
            "final_drive",
            gear_mesh(
                d["fd_pinion"],
                d["fd_ring"],
                p.fd_pinion_radius_m,
                p.geometry_fd_ring_radius_m,
                p.stiffness_final_drive_mesh_n_per_m,
                damping_ns_per_m=p.damping_final_drive_contact_ns_per_m,
            ),
            p.final_drive_lash_m,
        ),
        *later,
    )
    channels = tuple(
        Channel(f"twist_{shaft}", (d[gauged.get(shaft, shafts[shaft][0])], d[shafts[shaft][1]]),
                (1.0, -1.0))
        for shaft in ("axle_left", "axle_right", "output_shaft"))
    load = RigLoad(
        dofs=(d["hub_left"], d["hub_right"]),
        torque_sign=-1.0,
        arm_length_m=p.load_arm_length_m,
        mean_load_torque_nm=p.mean_load_torque_nm if with_bar else 0.0,
        g_m_per_s2=p.load_g_m_per_s2,
        with_bar=with_bar,
    )
    groups = RIG_MODE_GROUPS if k_fly is None else {**RIG_MODE_GROUPS,
                                                    "shuffle": (d["flywheel"], d[fly_right])}
    if parts:
        groups = {**groups, **{spec.name.replace("_", " "): (d[spec.name],) for spec in parts}}
    return asm.build("rig", channels, params_path=p.source_path, mode_groups=groups,
                     mode_pairs=RIG_MODE_PAIRS, load=load)  # fmt: skip


def check_assembly(p: RigParams, source: str) -> None:
    """Assemble the model once; K must be symmetric positive semi-definite, the modes physical."""
    check_assembled(lambda: build_rig(p), source, None, 0)


def load_rig_params(path: Path | str | None = None) -> RigParams:
    """Read and validate a rig parameter file (default: the shipped, fitted one)."""
    return load_validated(path, DEFAULT_RIG_PARAMS, params_from_mapping, check_assembly)


def build(params_path: Path | None = None, **options: Any) -> System:
    """Registry entry (``twin.powertrain.models.MODELS["rig"]``)."""
    unknown = set(options) - {"with_bar"}
    if unknown:
        raise ModelError(f"model 'rig': unknown option(s) {', '.join(sorted(unknown))}")
    return build_rig(load_rig_params(params_path), with_bar=bool(options.get("with_bar", True)))
