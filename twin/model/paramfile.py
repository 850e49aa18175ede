"""Rig parameters: a frozen dataclass and a validating TOML loader.

The file (``twin/model/params/rig.toml``) is organised in sections; the dataclass field is
``<section>_<key>`` (``[inertia] hub_kgm2`` -> ``RigParams.inertia_hub_kgm2``). Every key is
required but those of :data:`OPTIONAL_KEYS` (per-side hub inertias, a flywheel shaft), unknown
keys are rejected, values must be numbers, and physical sanity is checked. After the field checks
the model is assembled once and its stiffness matrix checked for symmetry and positive
semi-definiteness (the loader, :func:`twin.model.rig.load_rig_params`, sits with the
model it assembles). Every failure is a :class:`twin.errors.ParameterError` that names the file,
the key and the problem.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from twin.errors import ParameterError, TwinError

if TYPE_CHECKING:
    from twin.model.system import System

P = TypeVar("P")

DEFAULT_RIG_PARAMS = Path(__file__).resolve().parent / "params" / "rig.toml"

# Section of each key; the field name is f"{section}_{key}".
_SECTIONS = ("inertia", "stiffness", "damping", "geometry", "clearance", "load")

# Physical ranges of a vehicle driveline by key suffix (lo, hi, unit), for every parameter file.
# The shipped files lie well inside (inertia 4e-5..304 kg m2, shaft stiffness 1e4..8e5 N m/rad,
# mesh stiffness 1e7..1.3e9 N/m); the bounds refuse typos and unit slips (1e-30, 1e300).
PHYSICAL_RANGES: dict[str, tuple[float, float, str]] = {
    "_kgm2": (1e-6, 1e5, "kg m2"),
    "_nm_per_rad": (1.0, 1e10, "N m/rad"),
    "_n_per_m": (1e3, 1e12, "N/m"),
    "_nms_per_rad": (0.0, 1e6, "N m s/rad"),
    "_ns_per_m": (0.0, 1e8, "N s/m"),
    "radius_m": (1e-3, 5.0, "m"),
    "arm_m": (1e-3, 10.0, "m"),
    "mass_kg": (0.0, 1e5, "kg"),
    "g_m_per_s2": (0.1, 100.0, "m/s2"),
}
# Natural frequencies (Hz) an assembled driveline model must have; the stiffest shipped mode is
# 18 kHz (at-detailed), the softest 1.4 Hz (rig).
MODE_RANGE_HZ = (0.01, 5e4)


@dataclass(frozen=True)
class FrictionSpec:
    """``[[friction]]``: Coulomb friction with stiction on a coordinate (to ground, or relative
    to ``relative_to``); torques in N m, stiction >= torque. Zero torque and stiction: off."""

    name: str
    coordinate: str
    relative_to: str | None
    torque_nm: float
    stiction_torque_nm: float


@dataclass(frozen=True)
class ExtraClearanceSpec:
    """``[[extra_clearance]]``: a dead zone of ``lash_deg`` (total) in series with a named shaft
    (axle splines, propeller-shaft joints).

    Without ``stiffness_nm_per_rad``/``inertia_kgm2`` the shaft's own spring gets the dead zone.
    With both, the clearance is a part of its own: a contact of that stiffness at the shaft's
    driveline end, then a coordinate named ``name`` with that inertia (the spline's hub and the
    shaft end), then the shaft spring. A gauge on that shaft then measures the shaft's elastic
    twist only, as a strain gauge does, not the gap.
    """

    name: str
    shaft: str
    lash_deg: float
    stiffness_nm_per_rad: float | None = None
    inertia_kgm2: float | None = None

    @property
    def has_part(self) -> bool:
        return self.inertia_kgm2 is not None


@dataclass(frozen=True)
class StiffeningSpec:
    """``[tyre_stiffening]``: beyond a twist of +-``breakpoint_rad`` each tyre is stiffer by
    ``extra_stiffness_nm_per_rad`` (piecewise-linear stiffening)."""

    breakpoint_rad: float
    extra_stiffness_nm_per_rad: float


@dataclass(frozen=True)
class RigOptions:
    """The optional physics of a rig parameter file; all absent by default (viscous model)."""

    frictions: tuple[FrictionSpec, ...] = ()
    extra_clearances: tuple[ExtraClearanceSpec, ...] = ()
    tyre_stiffening: StiffeningSpec | None = None


OPTION_SECTIONS = ("friction", "extra_clearance", "tyre_stiffening")
# Optional keys of the core sections (default: the value of the shared key they refine).
OPTIONAL_KEYS: dict[str, tuple[str, ...]] = {"inertia": ("hub_left_kgm2", "hub_right_kgm2"),
                                             "stiffness": ("flywheel_shaft_nm_per_rad",)}


@dataclass(frozen=True)
class RigParams:
    """Every number of the grounded-at-parking-pawl rig model (SI unless the name says deg)."""

    # inertia
    inertia_trans_ring_gear_kgm2: float
    inertia_output_shaft_kgm2: float
    inertia_propshaft_mid_kgm2: float
    inertia_fd_pinion_kgm2: float
    inertia_fd_ring_kgm2: float
    inertia_hub_kgm2: float
    inertia_torsion_bar_kgm2: float
    inertia_tyre_kgm2: float
    inertia_flywheel_kgm2: float
    # stiffness
    stiffness_parking_pawl_n_per_m: float
    stiffness_output_shaft_nm_per_rad: float
    stiffness_propshaft_front_nm_per_rad: float
    stiffness_propshaft_rear_nm_per_rad: float
    stiffness_final_drive_mesh_n_per_m: float
    stiffness_axle_left_nm_per_rad: float
    stiffness_axle_right_nm_per_rad: float
    stiffness_tyre_nm_per_rad: float
    stiffness_tyre_roller_n_per_m: float
    # damping
    damping_output_shaft_nms_per_rad: float
    damping_propshaft_nms_per_rad: float
    damping_axle_nms_per_rad: float
    damping_tyre_nms_per_rad: float
    damping_tyre_inertial_each_nms_per_rad: float
    damping_tyre_roller_ns_per_m: float
    damping_parking_pawl_contact_ns_per_m: float
    damping_final_drive_contact_ns_per_m: float
    # geometry
    geometry_parking_pawl_radius_m: float
    geometry_fd_ring_radius_m: float
    geometry_final_drive_ratio: float
    geometry_tyre_radius_m: float
    geometry_flywheel_radius_m: float
    # clearance
    clearance_parking_pawl_lash_m: float
    clearance_final_drive_lash_deg: float
    # load
    load_arm_length_m: float
    load_electromagnet_mass_kg: float
    load_torsion_bar_mass_kg: float
    load_torsion_bar_cg_arm_m: float
    load_g_m_per_s2: float
    # where the numbers came from (not a file key)
    source_path: str = ""
    # optional sections (friction, extra clearances, stiffening tyre)
    options: RigOptions = RigOptions()
    # optional keys: one side's hub inertia where the sides differ (None: inertia_hub_kgm2)
    inertia_hub_left_kgm2: float | None = None
    inertia_hub_right_kgm2: float | None = None
    # optional key: the shaft between the left and right flywheels; None: one rigid flywheel set
    stiffness_flywheel_shaft_nm_per_rad: float | None = None

    def hub_kgm2(self, side: str) -> float:
        """The hub inertia of ``side`` ("left"/"right"): its own key, else the shared one."""
        own = self.inertia_hub_left_kgm2 if side == "left" else self.inertia_hub_right_kgm2
        return self.inertia_hub_kgm2 if own is None else own

    @property
    def final_drive_lash_m(self) -> float:
        """Final drive lash converted from degrees at the ring gear to metres at its radius."""
        return math.radians(self.clearance_final_drive_lash_deg) * self.geometry_fd_ring_radius_m

    @property
    def fd_pinion_radius_m(self) -> float:
        return self.geometry_fd_ring_radius_m / self.geometry_final_drive_ratio

    @property
    def mean_load_torque_nm(self) -> float:
        """T_M per side: weight moment of electromagnet (at the arm) plus overhanging bar."""
        return self.load_g_m_per_s2 * (
            self.load_electromagnet_mass_kg * self.load_arm_length_m
            + self.load_torsion_bar_mass_kg * self.load_torsion_bar_cg_arm_m
        )


def section_keys(cls: type, sections: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """Required keys per section of a parameter dataclass whose fields are ``<section>_<key>``."""
    out: dict[str, list[str]] = {s: [] for s in sections}
    for f in fields(cls):
        if f.name not in ("source_path", "options") and f.default is not None:
            section, key = f.name.split("_", 1)
            out[section].append(key)
    return {s: tuple(k) for s, k in out.items()}


def validated_values(
    data: dict[str, Any], source: str, expected: dict[str, tuple[str, ...]],
    check: Callable[[str, str, float], str | None],
    optional: dict[str, tuple[str, ...]] | None = None,
) -> dict[str, float]:
    """``{"<section>_<key>": value}`` from a parsed TOML document, every key required but those
    of ``optional`` (section -> keys; absent ones are not in the result).

    Unknown or missing sections and keys, non-numbers and values ``check(section, key, value)``
    objects to raise ParameterError naming ``source`` and the key.
    """
    optional = optional or {}
    for section in data:
        if section not in expected:
            raise ParameterError(f"{source}: unknown section [{section}]")
    values: dict[str, float] = {}
    for section, keys in expected.items():
        table = data.get(section)
        if not isinstance(table, dict):
            raise ParameterError(f"{source}: missing section [{section}]")
        extra = optional.get(section, ())
        for key in table:
            if key not in keys and key not in extra:
                raise ParameterError(f"{source}: unknown key {section}.{key}")
        for key in keys + tuple(k for k in extra if k in table):
            if key not in table:
                raise ParameterError(f"{source}: missing key {section}.{key}")
            raw = table[key]
            if isinstance(raw, bool) or not isinstance(raw, int | float):
                raise ParameterError(
                    f"{source}: key {section}.{key} must be a number, got {type(raw).__name__} "
                    f"{raw!r}"
                )
            problem = check(section, key, float(raw))
            if problem:
                raise ParameterError(f"{source}: key {section}.{key} = {raw!r}: {problem}")
            values[f"{section}_{key}"] = float(raw)
    return values


def file_keys() -> dict[str, tuple[str, ...]]:
    """Required keys of each section of a rig parameter file."""
    return section_keys(RigParams, _SECTIONS)


def _check_value(section: str, key: str, value: float) -> str | None:
    """Problem with one value, or None if it is sane."""
    if not math.isfinite(value):
        return "must be finite"
    if section == "damping":
        return None if value >= 0.0 else "damping must be >= 0"
    if section == "clearance":
        if key == "final_drive_lash_deg":
            return None if 0.0 < value <= 10.0 else "lash must be in (0, 10] deg"
        return None if 0.0 < value <= 0.02 else "lash must be in (0, 20 mm]"
    return None if value > 0.0 else "must be positive"


def range_problem(key: str, value: float) -> str | None:
    """Why ``value`` of a parameter key is outside :data:`PHYSICAL_RANGES`, or None."""
    for suffix, (lo, hi, unit) in PHYSICAL_RANGES.items():
        if key.endswith(suffix):
            if lo <= value <= hi:
                return None
            return f"outside the physical range {lo:g}..{hi:g} {unit} of a vehicle driveline"
    return None


def _rig_problem(section: str, key: str, value: float) -> str | None:
    return _check_value(section, key, value) or range_problem(key, value)


def _table_value(table: dict[str, Any], where: str, key: str, source: str,
                 kind: type, default: Any = None) -> Any:
    """A required (``default`` None) or optional number or name of an option table."""
    if key not in table:
        if default is not None:
            return default
        raise ParameterError(f"{source}: missing key {where}.{key}")
    raw = table[key]
    if kind is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw):
            raise ParameterError(f"{source}: key {where}.{key} must be a finite number, got "
                                 f"{raw!r}")
        return float(raw)
    if not isinstance(raw, str) or not raw:
        raise ParameterError(f"{source}: key {where}.{key} must be a name, got {raw!r}")
    return raw


def _check_table_keys(table: Any, where: str, allowed: tuple[str, ...], source: str) -> None:
    if not isinstance(table, dict):
        raise ParameterError(f"{source}: {where} must be a table")
    for key in table:
        if key not in allowed:
            raise ParameterError(f"{source}: unknown key {where}.{key}")


def options_from_mapping(data: dict[str, Any], source: str) -> RigOptions:
    """The optional sections ``[[friction]]``, ``[[extra_clearance]]``, ``[tyre_stiffening]``.

    Each is validated here (keys, types, signs: ParameterError naming the key); coordinate and
    shaft names are checked when the model is assembled.
    """
    frictions = []
    raw_f = data.get("friction", [])
    if not isinstance(raw_f, list):
        raise ParameterError(f"{source}: [friction] must be an array of tables ([[friction]])")
    for k, table in enumerate(raw_f):
        where = f"friction[{k}]"
        _check_table_keys(table, where, ("name", "coordinate", "relative_to", "torque_nm",
                                         "stiction_torque_nm"), source)
        coordinate = _table_value(table, where, "coordinate", source, str)
        torque = _table_value(table, where, "torque_nm", source, float)
        stiction = _table_value(table, where, "stiction_torque_nm", source, float, torque)
        if torque < 0.0:
            raise ParameterError(f"{source}: key {where}.torque_nm = {torque!r}: must be >= 0")
        if not torque <= stiction:
            raise ParameterError(
                f"{source}: key {where}.stiction_torque_nm = {stiction!r}: need 0 <= torque_nm "
                f"({torque!r}) <= stiction_torque_nm"
            )
        name = _table_value(table, where, "name", source, str, f"friction_{coordinate}")
        relative = (_table_value(table, where, "relative_to", source, str)
                    if "relative_to" in table else None)
        frictions.append(FrictionSpec(name, coordinate, relative, torque, stiction))
    extras = []
    raw_c = data.get("extra_clearance", [])
    if not isinstance(raw_c, list):
        raise ParameterError(
            f"{source}: [extra_clearance] must be an array of tables ([[extra_clearance]])")
    for k, table in enumerate(raw_c):
        where = f"extra_clearance[{k}]"
        _check_table_keys(table, where, ("name", "shaft", "lash_deg", "stiffness_nm_per_rad",
                                         "inertia_kgm2"), source)
        shaft = _table_value(table, where, "shaft", source, str)
        lash = _table_value(table, where, "lash_deg", source, float)
        if not 0.0 < lash <= 10.0:
            raise ParameterError(f"{source}: key {where}.lash_deg = {lash!r}: lash must be in "
                                 "(0, 10] deg")
        name = _table_value(table, where, "name", source, str, f"{shaft}_lash")
        extras.append(ExtraClearanceSpec(name, shaft, lash,
                                         *_clearance_part(table, where, source)))
    stiff = None
    if "tyre_stiffening" in data:
        table = data["tyre_stiffening"]
        where = "tyre_stiffening"
        _check_table_keys(table, where, ("breakpoint_rad", "extra_stiffness_nm_per_rad"),
                          source)
        bp = _table_value(table, where, "breakpoint_rad", source, float)
        extra = _table_value(table, where, "extra_stiffness_nm_per_rad", source, float)
        if not 0.0 < bp <= 0.5:
            raise ParameterError(f"{source}: key {where}.breakpoint_rad = {bp!r}: must be in "
                                 "(0, 0.5] rad")
        problem = "must be positive" if not extra > 0.0 else range_problem(
            "extra_stiffness_nm_per_rad", extra)
        if problem:
            raise ParameterError(
                f"{source}: key {where}.extra_stiffness_nm_per_rad = {extra!r}: {problem}")
        stiff = StiffeningSpec(bp, extra)
    return RigOptions(tuple(frictions), tuple(extras), stiff)


def _clearance_part(table: dict[str, Any], where: str, source: str
                    ) -> tuple[float | None, float | None]:
    """An extra clearance's own contact stiffness and inertia: both or neither."""
    keys = ("stiffness_nm_per_rad", "inertia_kgm2")
    given = [k for k in keys if k in table]
    if not given:
        return None, None
    if len(given) == 1:
        missing = next(k for k in keys if k not in given)
        raise ParameterError(f"{source}: missing key {where}.{missing}: a clearance with its "
                             f"own part needs both {' and '.join(keys)}")
    out = []
    for key in keys:
        v = _table_value(table, where, key, source, float)
        problem = "must be positive" if not v > 0.0 else range_problem(key, v)
        if problem:
            raise ParameterError(f"{source}: key {where}.{key} = {v!r}: {problem}")
        out.append(v)
    return out[0], out[1]


def params_from_mapping(data: dict[str, Any], source: str) -> RigParams:
    """Validate a parsed TOML document and build :class:`RigParams` (no assembly check)."""
    options = options_from_mapping(data, source)
    core = {k: v for k, v in data.items() if k not in OPTION_SECTIONS}
    values = validated_values(core, source, file_keys(), _rig_problem, OPTIONAL_KEYS)
    p = RigParams(**values, source_path=source, options=options)
    ring_rad = p.clearance_parking_pawl_lash_m / p.geometry_parking_pawl_radius_m
    if ring_rad > 0.5:
        raise ParameterError(
            f"{source}: key clearance.parking_pawl_lash_m = {p.clearance_parking_pawl_lash_m!r}: "
            f"{math.degrees(ring_rad):.1f} deg at the ring radius is not a sane pawl lash"
        )
    if p.load_torsion_bar_cg_arm_m > p.load_arm_length_m * 2.0:
        raise ParameterError(
            f"{source}: key load.torsion_bar_cg_arm_m: centre of gravity beyond twice the arm"
        )
    return p


def check_natural_frequencies(system: System, state: tuple[int, ...], n_rigid: int,
                              source: str) -> NDArray[np.float64]:
    """Undamped natural frequencies (Hz, ascending) of ``system`` in a contact state.

    The model must have exactly ``n_rigid`` rigid-body modes (below the lower bound of
    :data:`MODE_RANGE_HZ`) and every other mode within it; else ParameterError naming the
    coordinate that moves most in the offending mode (its inertia and stiffness keys are the
    ones to check). Also refuses an inertia matrix that is not positive definite.
    """
    f_lo, f_hi = MODE_RANGE_HZ
    m = np.asarray(system.inertia_kgm2, dtype=float)
    k = np.asarray(system.contact_stiffness(state), dtype=float)
    try:
        chol = np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        raise ParameterError(f"{source}: assembled inertia matrix is not positive definite; "
                             "check the inertia section") from None
    # eigenproblem K phi = w2 M phi as the symmetric L^-1 K L^-T v = w2 v
    a = np.linalg.solve(chol, np.linalg.solve(chol, k).T)
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{source}: model matrices overflow; check inertia and stiffness")
    w2, v = np.linalg.eigh(0.5 * (a + a.T))
    f_hz: NDArray[np.float64] = np.sqrt(np.maximum(w2, 0.0)) / (2.0 * np.pi)

    def coordinate(i: int) -> str:
        return system.dof_names[int(np.argmax(np.abs(v[:, i])))]

    rigid = int(np.sum(f_hz < f_lo))
    if rigid != n_rigid:
        i = n_rigid if rigid > n_rigid else rigid  # the first mode in the wrong class
        raise ParameterError(
            f"{source}: {rigid} mode(s) below {f_lo:g} Hz where the model has {n_rigid} "
            f"rigid-body mode(s) (mode {i + 1} at {f_hz[i]:.3g} Hz mostly in coordinate "
            f"{coordinate(i)!r}): check the inertia and stiffness keys of that part"
        )
    if f_hz[-1] > f_hi:
        raise ParameterError(
            f"{source}: natural frequency {f_hz[-1]:.3g} Hz is above {f_hi:g} Hz (mode mostly "
            f"in coordinate {coordinate(len(f_hz) - 1)!r}): check the inertia and stiffness "
            "keys of that part"
        )
    return f_hz


def check_assembled(build: Callable[[], System], source: str, state: tuple[int, ...] | None,
                    n_rigid: int) -> None:
    """Assemble a model from its parameter file once: it must build, K must be symmetric
    positive semi-definite and its modes physical (:func:`check_natural_frequencies` in
    ``state``; None: every clearance closed on its loaded flank)."""
    try:
        system = build()
    except TwinError as exc:
        raise ParameterError(f"{source}: model does not assemble: {exc}") from exc
    check_stiffness(system.stiffness_nm_per_rad, source)
    if state is None:
        state = tuple(1 for _ in system.clearances)
    check_natural_frequencies(system, state, n_rigid, source)


def load_validated(path: Path | str | None, default: Path,
                   from_mapping: Callable[[dict[str, Any], str], P],
                   check: Callable[[P, str], None]) -> P:
    """Read a parameter file (``default`` when ``path`` is None), build its record, check it."""
    file = Path(path) if path is not None else default
    source = str(file)
    params = from_mapping(read_toml(file), source)
    check(params, source)
    return params


def check_stiffness(k: NDArray[np.float64], source: str) -> NDArray[np.float64]:
    """An assembled K (n, n) must be symmetric positive semi-definite; returns its eigenvalues."""
    if not np.allclose(k, k.T, rtol=1e-12, atol=0.0):
        raise ParameterError(f"{source}: assembled stiffness matrix is not symmetric")
    eig: NDArray[np.float64] = np.linalg.eigvalsh(k).astype(np.float64)
    if eig.min() < -1e-9 * max(abs(eig.max()), 1.0):
        raise ParameterError(
            f"{source}: assembled stiffness matrix is not positive semi-definite "
            f"(eigenvalue {eig.min():.3g}); check the stiffness section"
        )
    return eig


def offending_line(text: str, exc: tomllib.TOMLDecodeError) -> str:
    """Quote the line a TOML error points at, so the message names the key being written."""
    m = re.search(r"at line (\d+)", str(exc))
    lines = text.splitlines()
    if m is None or not 1 <= int(m.group(1)) <= len(lines):
        return ""
    return f"; line {m.group(1)}: {lines[int(m.group(1)) - 1].strip()!r}"


def read_text(file: Path, what: str = "parameter file") -> str:
    """The UTF-8 text of ``file`` (a parameter file, or the ``what`` the messages name); an
    unreadable or non-UTF-8 file raises ParameterError naming the file and the problem."""
    try:
        return file.read_text(encoding="utf-8")
    except OSError as exc:
        raise ParameterError(f"{file}: cannot read {what}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ParameterError(
            f"{file}: not a UTF-8 text file (byte {exc.start}: {exc.reason})"
        ) from exc


def read_toml(file: Path, what: str = "parameter file") -> dict[str, Any]:
    """A TOML document (a parameter file, or the ``what`` the messages name, e.g. a rig file);
    unreadable or invalid files raise ParameterError naming the file and the problem."""
    source = str(file)
    text = read_text(file, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(
            f"{source}: not valid TOML: {exc}{offending_line(text, exc)}"
        ) from exc
