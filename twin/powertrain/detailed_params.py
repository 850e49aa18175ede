"""Parameters of the detailed 26-DOF AT powertrain: a frozen dataclass and a validating loader.

The file (``twin/model/params/at_detailed.toml``) has the sections ``[inertia]``, ``[stiffness]``
and ``[geometry]``; the dataclass field is ``<section>_<key>`` as for the rig
(``twin.model.paramfile``). Every key is required, unknown keys are rejected, values must be finite
positive numbers (``planet_branches_count`` a whole number), and the assembled stiffness matrix must
be symmetric positive semi-definite (the loader,
:func:`twin.powertrain.detailed.load_detailed_params`, sits with the model it assembles). Failures
are :class:`twin.errors.ParameterError` naming file, key and problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twin.errors import ParameterError
from twin.model.paramfile import range_problem, section_keys, validated_values

DEFAULT_DETAILED_PARAMS = (
    Path(__file__).resolve().parents[1] / "model" / "params" / "at_detailed.toml"
)
_SECTIONS = ("inertia", "stiffness", "geometry")


@dataclass(frozen=True)
class DetailedParams:
    """Every number of the detailed AT powertrain model (SI units, in the names)."""

    # inertia (per part; "each" = one of several identical parts)
    inertia_turbine_kgm2: float
    inertia_clutch_drum_kgm2: float
    inertia_c1_hub_kgm2: float
    inertia_c24_hub_kgm2: float
    inertia_c3_drum_kgm2: float
    inertia_forward_sun_kgm2: float
    inertia_short_pinion_each_kgm2: float
    inertia_long_pinion_each_kgm2: float
    inertia_rear_sun_kgm2: float
    inertia_carrier_kgm2: float
    inertia_ring_gear_kgm2: float
    inertia_upper_uj_kgm2: float
    inertia_propshaft_tube_kgm2: float
    inertia_fd_pinion_kgm2: float
    inertia_fd_ring_kgm2: float
    inertia_spider_each_kgm2: float
    inertia_side_gear_each_kgm2: float
    inertia_hub_left_kgm2: float
    inertia_hub_right_kgm2: float
    inertia_tyre_each_kgm2: float
    inertia_flywheel_each_kgm2: float
    # stiffness: shafts k1..k15 (N m/rad), meshes per pitch point (N/m)
    stiffness_input_shaft_nm_per_rad: float
    stiffness_forward_sun_shaft_nm_per_rad: float
    stiffness_carrier_shaft_nm_per_rad: float
    stiffness_rear_sun_shaft_nm_per_rad: float
    stiffness_output_shaft_nm_per_rad: float
    stiffness_propshaft_front_uj_nm_per_rad: float
    stiffness_propshaft_tube_each_nm_per_rad: float
    stiffness_propshaft_rear_uj_nm_per_rad: float
    stiffness_axle_left_nm_per_rad: float
    stiffness_tyre_each_nm_per_rad: float
    stiffness_axle_right_nm_per_rad: float
    stiffness_flywheel_shaft_nm_per_rad: float
    stiffness_sun_short_pinion_mesh_n_per_m: float
    stiffness_short_long_pinion_mesh_n_per_m: float
    stiffness_long_pinion_rear_sun_mesh_n_per_m: float
    stiffness_long_pinion_ring_mesh_n_per_m: float
    stiffness_hypoid_mesh_n_per_m: float
    stiffness_spider_mesh_n_per_m: float
    # geometry
    geometry_planet_branches_count: float
    geometry_forward_sun_radius_m: float
    geometry_short_pinion_radius_m: float
    geometry_long_pinion_radius_m: float
    geometry_rear_sun_radius_m: float
    geometry_ring_gear_radius_m: float
    geometry_fd_ring_radius_m: float
    geometry_final_drive_ratio: float
    geometry_spider_radius_m: float
    geometry_side_gear_radius_m: float
    geometry_tyre_radius_m: float
    geometry_flywheel_radius_m: float
    source_path: str = ""

    @property
    def fd_pinion_radius_m(self) -> float:
        return self.geometry_fd_ring_radius_m / self.geometry_final_drive_ratio

    @property
    def planet_branches(self) -> int:
        return int(self.geometry_planet_branches_count)


def file_keys() -> dict[str, tuple[str, ...]]:
    """Required keys of each section of a detailed-model parameter file."""
    return section_keys(DetailedParams, _SECTIONS)


def _problem(section: str, key: str, value: float) -> str | None:
    if not (math.isfinite(value) and value > 0.0):
        return "must be positive and finite"
    if key == "planet_branches_count" and value != int(value):
        return "must be a whole number"
    if key == "planet_branches_count" and not 1 <= value <= 8:
        return "must be 1..8"
    if key.endswith("ratio") and not 0.2 <= value <= 10.0:
        return "gear ratio must be in [0.2, 10]"
    return range_problem(key, value)


def params_from_mapping(data: dict[str, Any], source: str) -> DetailedParams:
    """Validate a parsed TOML document and build :class:`DetailedParams` (no assembly check)."""
    values = validated_values(data, source, file_keys(), _problem)
    p = DetailedParams(**values, source_path=source)
    spanned = p.geometry_rear_sun_radius_m + 2.0 * p.geometry_long_pinion_radius_m
    if abs(spanned - p.geometry_ring_gear_radius_m) > 1e-3 * p.geometry_ring_gear_radius_m:
        raise ParameterError(
            f"{source}: key geometry.ring_gear_radius_m = {p.geometry_ring_gear_radius_m!r}: "
            f"must equal rear_sun_radius_m + 2 long_pinion_radius_m = {spanned:.6g} "
            "(the long pinion meshes both)"
        )
    if p.geometry_side_gear_radius_m >= p.geometry_fd_ring_radius_m:
        raise ParameterError(
            f"{source}: key geometry.side_gear_radius_m: side gears must fit inside the ring gear"
        )
    return p
