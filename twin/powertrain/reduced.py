"""The reduced 10-DOF automatic-transmission powertrain (paper section 5.1, figure 8, eq. 13-17).

Coordinates (index name), rotations in rad about each part's own axis::

    [0 turbine]--k1--[1 clutch_drum]--k2--[2 trans_driving]==mesh 3-4 (lash)==[3 trans_driven]
        (engine, flywheel and turbine lumped; engine torque and turbine drag act here)
    [3 trans_driven]--k4--[4 universal_joint]--k5--[5 fd_pinion]==mesh 6-7 (lash)==[6 fd_ring]
    [6 fd_ring]--k7 (right axle)--[7 hub_right]--k8 (right tyre)--+
    [6 fd_ring]--k9 (left axle)---[8 hub_left]---k10 (left tyre)--+--[9 tyre_vehicle]
        (J_10 = J_tire + r_tire^2 m_v; gradient torque and drag act here, brakes at the hubs)

Gear meshes use the paper's non-reversing convention (eq. 14), so every rigid-body ratio is
positive: ``n_T = r_driven / r_driving`` and ``n_F = r_ring / r_pinion``. Mesh displacements are
``x = r_driving theta_2 - r_driven theta_3`` and ``x = r_pinion theta_5 - r_ring theta_6``; a drive
torque at the turbine compresses both positive, so **side +1 of both clearances is the drive
flank** and side -1 the coast flank. Channels (rad, positive under drive):
``twist_input_shaft = theta_0 - theta_1``, ``twist_axle_right = theta_6 - theta_7``,
``twist_axle_left = theta_6 - theta_8``.

Gear. Table 1 lists 2.393 / 1.480 / 1.000 / 0.677; the reduced model of section 5.1 states 1.47 for
second gear. The reduced model is built and fitted with 1.47 (its table 2 frequencies and the
eigenvector entries 0.68 = 1/1.47 belong to it), so ``gear=2`` uses the file's ``trans_ratio``
(1.47) and ``table1_ratio=True`` switches to 1.480; the other gears use table 1. Only the ratio
changes with the gear (the driven radius), not the lumped inertias.

Damping. Each stiffness element carries a parallel viscous damper (C of the same form as K, paper
5.3) except the two clearance meshes, whose always-acting damping is a small linear relative
damper between the gears (lubricant squeeze film, also active while the teeth are apart). The
turbine drag ``d_1`` (paper 5.3) enters C as a diagonal term at the turbine; the transient
experiment adds back ``d_1`` times the mean turbine speed as an input torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import ModelError, ParameterError
from twin.model.elements import (
    Assembler,
    ClearanceElement,
    Inertia,
    InertialDamper,
    LinearContact,
    ShaftDamper,
    ShaftSpring,
    gear_mesh,
)
from twin.model.paramfile import (
    check_natural_frequencies,
    check_stiffness,
    range_problem,
    read_toml,
    section_keys,
    validated_values,
)
from twin.model.system import Channel, System, Vehicle

DEFAULT_AT_PARAMS = Path(__file__).resolve().parents[1] / "model" / "params" / "at_powertrain.toml"

AT_DOFS: tuple[str, ...] = (
    "turbine",
    "clutch_drum",
    "trans_driving",
    "trans_driven",
    "universal_joint",
    "fd_pinion",
    "fd_ring",
    "hub_right",
    "hub_left",
    "tyre_vehicle",
)

# Table 1 overall transmission ratios; gear 2 of the reduced model uses the file value (1.47).
TABLE1_RATIOS: dict[int, float] = {1: 2.393, 2: 1.480, 3: 1.000, 4: 0.677}

_SECTIONS = ("inertia", "stiffness", "damping", "geometry", "clearance", "vehicle")

# Mode naming (twin.model.modal, by kinetic energy), close to the labels of the paper's table 2.
AT_MODE_GROUPS: dict[str, tuple[int, ...]] = {
    "driveline shuffle": (0,),
    "transmission": (1, 2, 3),
    "propeller shaft": (4, 5),
    "final drive ring": (6,),
    "axle right": (7,),
    "axle left": (8,),
    "vehicle": (9,),
}


@dataclass(frozen=True)
class PowertrainParams:
    """Every number of the reduced AT powertrain (SI; field = ``<section>_<key>`` of the file)."""

    # inertia
    inertia_turbine_kgm2: float
    inertia_clutch_drum_kgm2: float
    inertia_trans_driving_kgm2: float
    inertia_trans_driven_kgm2: float
    inertia_universal_joint_kgm2: float
    inertia_fd_pinion_kgm2: float
    inertia_fd_ring_kgm2: float
    inertia_hub_right_kgm2: float
    inertia_hub_left_kgm2: float
    inertia_tyres_kgm2: float
    # stiffness
    stiffness_input_shaft_nm_per_rad: float
    stiffness_forward_sun_shaft_nm_per_rad: float
    stiffness_trans_mesh_n_per_m: float
    stiffness_output_shaft_nm_per_rad: float
    stiffness_propshaft_nm_per_rad: float
    stiffness_fd_mesh_n_per_m: float
    stiffness_axle_right_nm_per_rad: float
    stiffness_tyre_right_nm_per_rad: float
    stiffness_axle_left_nm_per_rad: float
    stiffness_tyre_left_nm_per_rad: float
    # damping
    damping_input_shaft_nms_per_rad: float
    damping_forward_sun_shaft_nms_per_rad: float
    damping_trans_mesh_ns_per_m: float
    damping_output_shaft_nms_per_rad: float
    damping_propshaft_nms_per_rad: float
    damping_fd_mesh_ns_per_m: float
    damping_axle_nms_per_rad: float
    damping_tyre_nms_per_rad: float
    damping_turbine_drag_nms_per_rad: float
    # geometry
    geometry_trans_driving_radius_m: float
    geometry_trans_ratio: float
    geometry_fd_pinion_radius_m: float
    geometry_fd_ratio: float
    # clearance
    clearance_trans_mesh_lash_m: float
    clearance_fd_mesh_lash_m: float
    # vehicle
    vehicle_mass_kg: float
    vehicle_tyre_radius_m: float
    vehicle_g_m_per_s2: float
    source_path: str = ""

    @property
    def tyre_vehicle_inertia_kgm2(self) -> float:
        """J_10 = J_tire + r_tire^2 m_v (paper 5.1)."""
        return self.inertia_tyres_kgm2 + self.vehicle_tyre_radius_m**2 * self.vehicle_mass_kg


def file_keys() -> dict[str, tuple[str, ...]]:
    """Required keys of each section of an at-powertrain parameter file."""
    return section_keys(PowertrainParams, _SECTIONS)


def _problem(section: str, key: str, value: float) -> str | None:
    if not math.isfinite(value):
        return "must be finite"
    if section == "damping":
        return range_problem(key, value) if value >= 0.0 else "damping must be >= 0"
    if section == "clearance":
        return None if 0.0 < value <= 0.02 else "lash must be in (0, 20 mm]"
    if key.endswith("ratio"):
        return None if 0.2 <= value <= 10.0 else "gear ratio must be in [0.2, 10]"
    if not value > 0.0:
        return "must be positive"
    return range_problem(key, value)


def params_from_mapping(data: dict[str, Any], source: str) -> PowertrainParams:
    """Validate a parsed TOML document (every key required, numbers only, sane values)."""
    values = validated_values(data, source, file_keys(), _problem)
    return PowertrainParams(**values, source_path=source)


def load_powertrain_params(path: Path | str | None = None) -> PowertrainParams:
    """Read and validate an at-powertrain parameter file (default: the shipped one)."""
    file = Path(path) if path is not None else DEFAULT_AT_PARAMS
    return params_from_mapping(read_toml(file), str(file))


def gear_ratio(params: PowertrainParams, gear: int, *, table1_ratio: bool = False) -> float:
    """Transmission ratio n_T of a gear (see module doc for 1.47 vs 1.480)."""
    if gear not in TABLE1_RATIOS:
        raise ModelError(f"model 'at-powertrain': gear must be 1..4, got {gear!r}")
    if gear == 2 and not table1_ratio:
        return params.geometry_trans_ratio
    return TABLE1_RATIOS[gear]


def build_powertrain(
    params: PowertrainParams,
    *,
    gear: int = 2,
    table1_ratio: bool = False,
    turbine_drag_nms_per_rad: float | None = None,
) -> System:
    """Assemble the reduced AT powertrain.

    Parameters
    ----------
    params : the parameters (``twin/model/params/at_powertrain.toml``)
    gear : 1..4 (table 1)
    table1_ratio : use 1.480 instead of the reduced model's 1.47 in second gear
    turbine_drag_nms_per_rad : d_1 on the turbine; default the file value (2 N m s/rad); 0 gives
        table 3's first column

    Returns
    -------
    System with coordinates ``AT_DOFS``, clearances ``trans_mesh`` and ``fd_mesh`` (that order)
    and channels ``twist_input_shaft``, ``twist_axle_right``, ``twist_axle_left``.
    """
    p = params
    n_t = gear_ratio(p, gear, table1_ratio=table1_ratio)
    d1 = p.damping_turbine_drag_nms_per_rad if turbine_drag_nms_per_rad is None else float(
        turbine_drag_nms_per_rad
    )
    if not (math.isfinite(d1) and d1 >= 0.0):
        raise ModelError(f"model 'at-powertrain': turbine drag must be >= 0, got {d1!r}")
    r3 = p.geometry_trans_driving_radius_m
    r4 = n_t * r3
    r6 = p.geometry_fd_pinion_radius_m
    r7 = p.geometry_fd_ratio * r6
    d = {name: k for k, name in enumerate(AT_DOFS)}
    asm = Assembler(AT_DOFS)
    inertias = (
        p.inertia_turbine_kgm2, p.inertia_clutch_drum_kgm2, p.inertia_trans_driving_kgm2,
        p.inertia_trans_driven_kgm2, p.inertia_universal_joint_kgm2, p.inertia_fd_pinion_kgm2,
        p.inertia_fd_ring_kgm2, p.inertia_hub_right_kgm2, p.inertia_hub_left_kgm2,
        p.tyre_vehicle_inertia_kgm2,
    )  # fmt: skip
    asm.add(*(Inertia(k, j) for k, j in enumerate(inertias)))
    shafts = (
        ("turbine", "clutch_drum", p.stiffness_input_shaft_nm_per_rad,
         p.damping_input_shaft_nms_per_rad),
        ("clutch_drum", "trans_driving", p.stiffness_forward_sun_shaft_nm_per_rad,
         p.damping_forward_sun_shaft_nms_per_rad),
        ("trans_driven", "universal_joint", p.stiffness_output_shaft_nm_per_rad,
         p.damping_output_shaft_nms_per_rad),
        ("universal_joint", "fd_pinion", p.stiffness_propshaft_nm_per_rad,
         p.damping_propshaft_nms_per_rad),
        ("fd_ring", "hub_right", p.stiffness_axle_right_nm_per_rad, p.damping_axle_nms_per_rad),
        ("hub_right", "tyre_vehicle", p.stiffness_tyre_right_nm_per_rad,
         p.damping_tyre_nms_per_rad),
        ("fd_ring", "hub_left", p.stiffness_axle_left_nm_per_rad, p.damping_axle_nms_per_rad),
        ("hub_left", "tyre_vehicle", p.stiffness_tyre_left_nm_per_rad,
         p.damping_tyre_nms_per_rad),
    )  # fmt: skip
    for a, b, k, c in shafts:
        asm.add(ShaftSpring(d[a], d[b], k), ShaftDamper(d[a], d[b], c))
    meshes = (
        ("trans_mesh", "trans_driving", "trans_driven", r3, r4, p.stiffness_trans_mesh_n_per_m,
         p.damping_trans_mesh_ns_per_m, p.clearance_trans_mesh_lash_m),
        ("fd_mesh", "fd_pinion", "fd_ring", r6, r7, p.stiffness_fd_mesh_n_per_m,
         p.damping_fd_mesh_ns_per_m, p.clearance_fd_mesh_lash_m),
    )  # fmt: skip
    for name, a, b, ra, rb, k, c, lash in meshes:
        # stiffness only through the clearance; the lubricant damping acts in C at all times
        asm.add(
            ClearanceElement(name, gear_mesh(d[a], d[b], ra, rb, k), lash),
            LinearContact((d[a], d[b]), (ra, -rb), 0.0, c),
        )
    if d1 > 0.0:
        asm.add(InertialDamper(d["turbine"], d1))
    channels = (
        Channel("twist_input_shaft", (d["turbine"], d["clutch_drum"]), (1.0, -1.0)),
        Channel("twist_axle_right", (d["fd_ring"], d["hub_right"]), (1.0, -1.0)),
        Channel("twist_axle_left", (d["fd_ring"], d["hub_left"]), (1.0, -1.0)),
    )
    vehicle = Vehicle(
        trans_ratio=n_t,
        fd_ratio=p.geometry_fd_ratio,
        turbine_drag_nms_per_rad=d1,
        tyre_radius_m=p.vehicle_tyre_radius_m,
        vehicle_mass_kg=p.vehicle_mass_kg,
        g_m_per_s2=p.vehicle_g_m_per_s2,
        engine_dof=d["turbine"],
        tyre_dof=d["tyre_vehicle"],
        brake_dofs=(d["hub_right"], d["hub_left"]),
    )
    system = asm.build("at-powertrain", channels, params_path=p.source_path,
                       mode_groups=AT_MODE_GROUPS, vehicle=vehicle, gear=gear)  # fmt: skip
    _check_matrices(system, p.source_path)
    return system


def _check_matrices(system: System, source: str) -> None:
    """K (clearances closed) must be symmetric PSD with exactly one rigid-body mode."""
    eig = check_stiffness(system.contact_stiffness((1, 1)), source)
    scale = max(abs(float(eig.max())), 1.0)
    if int(np.sum(eig < 1e-9 * scale)) != 1:
        raise ParameterError(f"{source}: expected one rigid-body mode; check the stiffness section")
    check_natural_frequencies(system, (1, 1), 1, source)


def rigid_body_mode(system: System) -> np.ndarray:
    """Rigid-body eigenvector psi normalised to psi_turbine = 1 (paper 5.6), shape (n_dof,)."""
    v = system.require_vehicle()
    n_t, n_f = v.trans_ratio, v.fd_ratio
    psi = np.array([1.0, 1.0, 1.0] + [1.0 / n_t] * 3 + [1.0 / (n_t * n_f)] * 4)
    return psi


def build(params_path: Path | None = None, **options: Any) -> System:
    """Registry entry (``twin.powertrain.models.MODELS['at-powertrain']``).

    Options: ``gear`` (1..4, default 2), ``table1_ratio`` (bool), ``turbine_drag_nms_per_rad``
    (d_1, default the file's 2 N m s/rad), ``first_mode_damping`` (a target first-mode damping
    ratio, e.g. 0.025; d_1 is solved for it, overriding the drag option).
    """
    known = {"gear", "table1_ratio", "turbine_drag_nms_per_rad", "first_mode_damping"}
    unknown = set(options) - known
    if unknown:
        raise ModelError(
            f"model 'at-powertrain': unknown option(s) {', '.join(sorted(unknown))}; "
            f"known: {', '.join(sorted(known))}"
        )
    params = load_powertrain_params(params_path)
    gear = int(options.get("gear", 2))
    t1 = bool(options.get("table1_ratio", False))
    drag = options.get("turbine_drag_nms_per_rad")
    target = options.get("first_mode_damping")
    if target is not None:
        drag = drag_for_first_mode_damping(params, float(target), gear=gear, table1_ratio=t1)
    return build_powertrain(
        params, gear=gear, table1_ratio=t1,
        turbine_drag_nms_per_rad=None if drag is None else float(drag),
    )


def first_mode_damping(system: System) -> float:
    """Damping ratio of the lowest elastic mode (both meshes on the drive flank)."""
    # twin.model.modal imports scipy.linalg/optimize (~0.5 s), needed only for the
    # first_mode_damping option: lazy, for start-up
    from twin.model.modal import modal_analysis

    modes = [m for m in modal_analysis(system, (1, 1)).modes if not m.rigid]
    return modes[0].damping_ratio


def drag_for_first_mode_damping(
    params: PowertrainParams, target: float, *, gear: int = 2, table1_ratio: bool = False
) -> float:
    """Turbine drag d_1 (N m s/rad) that gives the first elastic mode the damping ratio ``target``.

    The first-mode damping grows monotonically with d_1 over the useful range, so a bracketing
    root find on [0, 50] N m s/rad is enough.
    """
    from scipy.optimize import brentq

    def zeta(d1: float) -> float:
        s = build_powertrain(params, gear=gear, table1_ratio=table1_ratio,
                             turbine_drag_nms_per_rad=d1)
        return first_mode_damping(s) - target

    lo, hi = zeta(0.0), zeta(50.0)
    if not lo <= 0.0 <= hi:
        raise ModelError(
            f"model 'at-powertrain': first_mode_damping {target!r} is outside the reach of the "
            f"turbine drag ({lo + target:.4f} .. {hi + target:.4f})"
        )
    return float(brentq(zeta, 0.0, 50.0, xtol=1e-6))

