"""The detailed 26-DOF torsional model of the AT powertrain on the rig (paper section 4, fig. 3).

Coordinates (paper number, name)::

     1 turbine --k1-- 2 clutch_drum                       (input shaft; converter unlocked)
     3 c1_hub   --k3-- 10 carrier                          (carrier shaft)
     4 c24_hub  --k2--  6 forward_sun                      (forward sun shaft)
     5 c3_drum  --k4--  9 rear_sun                         (rear sun shaft)
     6..11 Ravigneaux set: forward_sun, short_pinion, long_pinion, rear_sun, carrier, ring_gear
    11 ring_gear --k5-- 12 upper_uj                        (output shaft)
    12 --k6 (UJ)-- 13 --k7-- 14 --k8-- 15 --k9-- 16 --k10 (UJ)-- 17 fd_pinion   (propshaft: one
       tube in five elements, each lumping half its inertia on either end; k6 and k10 hold the UJs)
    17..22 final drive: fd_pinion, fd_ring, spider_a, side_gear_left, spider_b, side_gear_right
    20 side_gear_left  --k11-- 23 hub_left  --k12-- 24 tyre_left     (axle, tyre)
    22 side_gear_right --k13-- 25 hub_right --k14-- 26 tyre_right
    24, 26 tyres on the locomotive wheels, which share one shaft k15 (eq. 10)

The clutch drum and hubs 3-5 are joined or grounded per gear by :data:`GEAR_STATES` (table 1)
through :func:`twin.powertrain.constraints.apply_constraints`; grounding the spiders locks the
differential. Gears and rollers use the paper's non-reversing sign convention, so rigid-body ratios
are positive. The model is linear (no clearances) and undamped, as in the paper's eigen-analysis.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any

from twin.errors import ModelError
from twin.model.elements import Assembler, Inertia, ShaftSpring
from twin.model.paramfile import check_assembled, load_validated
from twin.model.system import Channel, System
from twin.powertrain.constraints import ConstraintState, apply_constraints
from twin.powertrain.detailed_params import (
    DEFAULT_DETAILED_PARAMS,
    DetailedParams,
    params_from_mapping,
)
from twin.powertrain.gearsets import FinalDriveDifferential, FlywheelShaft, RavigneauxSet

DETAILED_DOFS: tuple[str, ...] = (
    "turbine", "clutch_drum", "c1_hub", "c24_hub", "c3_drum",
    "forward_sun", "short_pinion", "long_pinion", "rear_sun", "carrier", "ring_gear",
    "upper_uj", "propshaft_1", "propshaft_2", "propshaft_3", "propshaft_4",
    "fd_pinion", "fd_ring", "spider_a", "side_gear_left", "spider_b", "side_gear_right",
    "hub_left", "tyre_left", "hub_right", "tyre_right",
)  # fmt: skip

# Table 1: clutch/brake state of each forward gear and its reported ratio (input / ring gear).
# The set has two radius ratios, so its four ratios are not independent: i2 = i1 + i4 - i1 i4.
# The radii take 1st (2.393) and 4th (0.677) exactly, which makes 2nd 1.450, 2 % below the
# table's 1.480 (the reduced model's n_T = 1.47 sits in between).
GEAR_STATES: dict[int, ConstraintState] = {
    1: ConstraintState("1st", joined=(("clutch_drum", "c24_hub"),), grounded=("carrier",)),
    2: ConstraintState("2nd", joined=(("clutch_drum", "c24_hub"),), grounded=("c3_drum",)),
    3: ConstraintState("3rd", joined=(("clutch_drum", "c24_hub", "c1_hub"),)),
    4: ConstraintState("4th", joined=(("clutch_drum", "c1_hub"),), grounded=("c3_drum",)),
}
TABLE1_RATIOS: dict[int, float] = {1: 2.393, 2: 1.480, 3: 1.000, 4: 0.677}
SPIDERS_GROUNDED = ("spider_a", "spider_b")

# Rows of the paper's table 2 and the detailed coordinate each stands for (the paper compares
# the forward sun and ring gear as the transmission's driving and driven gears).
TABLE2_COORDINATES: dict[str, str] = {
    "turbine": "turbine",
    "clutch drum": "clutch_drum",
    "transmission driving gears": "forward_sun",
    "transmission driven gears": "ring_gear",
    "universal joint": "upper_uj",
    "final drive pinion": "fd_pinion",
    "final drive ring": "fd_ring",
    "right hub": "hub_right",
    "left hub": "hub_left",
    "tire": "tyre_left",
}

_GROUPS: dict[str, tuple[str, ...]] = {
    "driveline shuffle": ("turbine",),  # the turbine swings against the vehicle
    "transmission": ("clutch_drum", "c1_hub", "c24_hub", "c3_drum", "forward_sun",
                     "short_pinion", "long_pinion", "rear_sun", "carrier", "ring_gear"),
    "propshaft": ("upper_uj", "propshaft_1", "propshaft_2", "propshaft_3", "propshaft_4"),
    "final drive": ("fd_pinion", "fd_ring", "spider_a", "side_gear_left", "spider_b",
                    "side_gear_right"),
    "axle left": ("hub_left",),
    "axle right": ("hub_right",),
    "tyres": ("tyre_left", "tyre_right"),
}  # fmt: skip
_PAIRS = {"axles": ("axle left", "axle right")}


def assemble(p: DetailedParams) -> System:
    """The unconstrained 26-DOF system (every clutch open, differential free).

    Returns
    -------
    System with coordinates ``DETAILED_DOFS``, no clearances, zero damping, and channels
    ``twist_input_shaft``, ``twist_output_shaft``, ``twist_axle_left``, ``twist_axle_right``.
    """
    d = {name: k for k, name in enumerate(DETAILED_DOFS)}
    asm = Assembler(DETAILED_DOFS)
    for name, j in (
        ("turbine", p.inertia_turbine_kgm2),
        ("clutch_drum", p.inertia_clutch_drum_kgm2),
        ("c1_hub", p.inertia_c1_hub_kgm2),
        ("c24_hub", p.inertia_c24_hub_kgm2),
        ("c3_drum", p.inertia_c3_drum_kgm2),
        ("upper_uj", p.inertia_upper_uj_kgm2),
        ("hub_left", p.inertia_hub_left_kgm2),
        ("hub_right", p.inertia_hub_right_kgm2),
        ("tyre_left", p.inertia_tyre_each_kgm2),
        ("tyre_right", p.inertia_tyre_each_kgm2),
    ):
        asm.add(Inertia(d[name], j))
    # the propshaft in five elements (k6..k10), each lumping half its inertia on either end
    chain = ("upper_uj", "propshaft_1", "propshaft_2", "propshaft_3", "propshaft_4", "fd_pinion")
    element = p.inertia_propshaft_tube_kgm2 / 5.0
    for a, b in itertools.pairwise(chain):
        asm.add_inertia(d[a], 0.5 * element)
        asm.add_inertia(d[b], 0.5 * element)
    shafts = (
        ("turbine", "clutch_drum", p.stiffness_input_shaft_nm_per_rad),  # k1
        ("c24_hub", "forward_sun", p.stiffness_forward_sun_shaft_nm_per_rad),  # k2
        ("c1_hub", "carrier", p.stiffness_carrier_shaft_nm_per_rad),  # k3
        ("c3_drum", "rear_sun", p.stiffness_rear_sun_shaft_nm_per_rad),  # k4
        ("ring_gear", "upper_uj", p.stiffness_output_shaft_nm_per_rad),  # k5
        ("upper_uj", "propshaft_1", p.stiffness_propshaft_front_uj_nm_per_rad),  # k6
        ("propshaft_1", "propshaft_2", p.stiffness_propshaft_tube_each_nm_per_rad),  # k7
        ("propshaft_2", "propshaft_3", p.stiffness_propshaft_tube_each_nm_per_rad),  # k8
        ("propshaft_3", "propshaft_4", p.stiffness_propshaft_tube_each_nm_per_rad),  # k9
        ("propshaft_4", "fd_pinion", p.stiffness_propshaft_rear_uj_nm_per_rad),  # k10
        ("side_gear_left", "hub_left", p.stiffness_axle_left_nm_per_rad),  # k11
        ("hub_left", "tyre_left", p.stiffness_tyre_each_nm_per_rad),  # k12
        ("side_gear_right", "hub_right", p.stiffness_axle_right_nm_per_rad),  # k13
        ("hub_right", "tyre_right", p.stiffness_tyre_each_nm_per_rad),  # k14
    )
    for a, b, k in shafts:
        asm.add(ShaftSpring(d[a], d[b], k))
    asm.add(
        RavigneauxSet(
            dofs=(
                d["forward_sun"],
                d["short_pinion"],
                d["long_pinion"],
                d["rear_sun"],
                d["carrier"],
                d["ring_gear"],
            ),
            forward_sun_radius_m=p.geometry_forward_sun_radius_m,
            short_pinion_radius_m=p.geometry_short_pinion_radius_m,
            long_pinion_radius_m=p.geometry_long_pinion_radius_m,
            rear_sun_radius_m=p.geometry_rear_sun_radius_m,
            ring_radius_m=p.geometry_ring_gear_radius_m,
            inertia_forward_sun_kgm2=p.inertia_forward_sun_kgm2,
            inertia_short_pinion_kgm2=p.inertia_short_pinion_each_kgm2,
            inertia_long_pinion_kgm2=p.inertia_long_pinion_each_kgm2,
            inertia_rear_sun_kgm2=p.inertia_rear_sun_kgm2,
            inertia_carrier_kgm2=p.inertia_carrier_kgm2,
            inertia_ring_kgm2=p.inertia_ring_gear_kgm2,
            mesh_stiffness_n_per_m=(
                p.stiffness_sun_short_pinion_mesh_n_per_m,
                p.stiffness_short_long_pinion_mesh_n_per_m,
                p.stiffness_long_pinion_rear_sun_mesh_n_per_m,
                p.stiffness_long_pinion_ring_mesh_n_per_m,
            ),
            n_planets=p.planet_branches,
        ),
        FinalDriveDifferential(
            dofs=(
                d["fd_pinion"],
                d["fd_ring"],
                d["spider_a"],
                d["side_gear_left"],
                d["spider_b"],
                d["side_gear_right"],
            ),
            pinion_radius_m=p.fd_pinion_radius_m,
            ring_radius_m=p.geometry_fd_ring_radius_m,
            spider_radius_m=p.geometry_spider_radius_m,
            side_gear_radius_m=p.geometry_side_gear_radius_m,
            inertia_pinion_kgm2=p.inertia_fd_pinion_kgm2,
            inertia_ring_kgm2=p.inertia_fd_ring_kgm2,
            inertia_spider_kgm2=p.inertia_spider_each_kgm2,
            inertia_side_gear_kgm2=p.inertia_side_gear_each_kgm2,
            hypoid_mesh_n_per_m=p.stiffness_hypoid_mesh_n_per_m,
            spider_mesh_n_per_m=p.stiffness_spider_mesh_n_per_m,
        ),
        FlywheelShaft(
            d["tyre_left"],
            d["tyre_right"],
            tyre_radius_m=p.geometry_tyre_radius_m,
            flywheel_radius_m=p.geometry_flywheel_radius_m,
            inertia_flywheel_i_kgm2=p.inertia_flywheel_each_kgm2,
            inertia_flywheel_j_kgm2=p.inertia_flywheel_each_kgm2,
            stiffness_nm_per_rad=p.stiffness_flywheel_shaft_nm_per_rad,
        ),
    )
    channels = (
        Channel("twist_input_shaft", (d["turbine"], d["clutch_drum"]), (1.0, -1.0)),
        Channel("twist_output_shaft", (d["ring_gear"], d["upper_uj"]), (1.0, -1.0)),
        Channel("twist_axle_left", (d["side_gear_left"], d["hub_left"]), (1.0, -1.0)),
        Channel("twist_axle_right", (d["side_gear_right"], d["hub_right"]), (1.0, -1.0)),
    )
    groups = {g: tuple(d[n] for n in names) for g, names in _GROUPS.items()}
    return asm.build("at-detailed", channels, params_path=p.source_path, mode_groups=groups,
                     mode_pairs=_PAIRS)  # fmt: skip


def check_assembly(p: DetailedParams, source: str) -> None:
    """Assemble the unconstrained model once: every clutch open leaves three rigid modes."""
    check_assembled(lambda: assemble(p), source, (), 3)


def load_detailed_params(path: Path | str | None = None) -> DetailedParams:
    """Read and validate a detailed-model parameter file (default: the shipped, fitted one)."""
    return load_validated(path, DEFAULT_DETAILED_PARAMS, params_from_mapping, check_assembly)


def build_detailed(
    p: DetailedParams, *, gear: int | None = 2, spiders_grounded: bool = True
) -> System:
    """The detailed model in one gear of table 1 (``gear=None``: every clutch open).

    In a gear with the spiders grounded the system has 22 coordinates and one rigid-body mode
    (the whole powertrain rolling with the flywheels).
    """
    system = assemble(p)
    if gear is None and not spiders_grounded:
        return system
    if gear is not None and gear not in GEAR_STATES:
        raise ModelError(f"model 'at-detailed': gear must be 1..4, got {gear!r}")
    state = GEAR_STATES[gear] if gear is not None else ConstraintState("free")
    grounded = state.grounded + (SPIDERS_GROUNDED if spiders_grounded else ())
    label = state.name + (", spiders grounded" if spiders_grounded else "")
    full = ConstraintState(label, state.joined, grounded)
    # the reduction's state name says whether the spiders are grounded
    return dataclasses.replace(apply_constraints(system, full, name="at-detailed"), gear=gear)


def build(params_path: Path | None = None, **options: Any) -> System:
    """Registry entry (``twin.powertrain.models.MODELS["at-detailed"]``).

    Options: ``gear`` 1..4 (default 2) or None for every clutch open; ``spiders_grounded``
    (default True, the differential locked as in the paper's eigen-analysis).
    """
    unknown = set(options) - {"gear", "spiders_grounded"}
    if unknown:
        raise ModelError(f"model 'at-detailed': unknown option(s) {', '.join(sorted(unknown))}")
    gear = options.get("gear", 2)
    if gear is not None and (isinstance(gear, bool) or not isinstance(gear, int)):
        raise ModelError(f"model 'at-detailed': gear must be 1..4, got {gear!r}")
    return build_detailed(
        load_detailed_params(params_path),
        gear=gear,
        spiders_grounded=bool(options.get("spiders_grounded", True)),
    )
