"""Free parameters of an identification and how their values become a parameter file.

A free parameter is a dotted key of the rig parameter file (``stiffness.axle_left_nm_per_rad``,
the naming of :mod:`twin.sweep.apply`), ``friction.torque_nm`` (the Coulomb torque of the
file's first ``[[friction]]`` element, the others scaled alike; one on the flywheel is added
when the file has none), ``extra_clearance.<name>.lash_deg`` (the lash of the file's
``[[extra_clearance]]`` of that name; the ``lash`` group takes every one the file declares) or
``gain.<channel>`` (a strain gauge's gain, mV/rad: not a model parameter, applied to the
simulated twist). Groups name sets of them (:data:`GROUPS`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.errors import TwinError
from twin.sweep.apply import dump_toml

FloatArray = NDArray[np.float64]


class IdentifyError(TwinError):
    """An identification that cannot be set up or run (names the option or parameter)."""


# group -> the parameters it frees (see the module doc for the naming)
GROUPS: dict[str, tuple[str, ...]] = {
    "friction": ("friction.torque_nm",),
    "damping": ("damping.tyre_nms_per_rad", "damping.tyre_inertial_each_nms_per_rad"),
    "lash": ("clearance.parking_pawl_lash_m", "clearance.final_drive_lash_deg"),
    "stiffness": ("stiffness.axle_left_nm_per_rad", "stiffness.axle_right_nm_per_rad",
                  "stiffness.tyre_nm_per_rad", "stiffness.output_shaft_nm_per_rad"),
    "inertia": ("inertia.hub_left_kgm2", "inertia.hub_right_kgm2"),
    "stiffening": ("tyre_stiffening.breakpoint_rad", "tyre_stiffening.extra_stiffness_nm_per_rad"),
    "T_M": ("load.electromagnet_mass_kg",),
    "gains": ("gain.output_shaft", "gain.axle_left", "gain.axle_right"),
}

# group -> experiments whose recordings carry information on it, and why (stated in results)
INFORMED_BY: dict[str, tuple[tuple[str, ...], str]] = {
    "friction": (("mass-release-1", "mass-release-2"),
                 "the linear (not exponential) decay of the first mode and where it stops"),
    "damping": (("mass-release-1", "mass-release-2"), "the decay of the first and axle modes"),
    "stiffness": (("mass-release-1", "mass-release-2"),
                  "the first and axle mode frequencies (the static twist only with known gains)"),
    "lash": (("mass-release-2", "rocking"),
             "a test reaching the far flank: experiment I never leaves the flank, a "
             "single-sided clunk comes back to the flank it left; a rocking test bangs on both"),
    "stiffening": (("mass-release-2", "rocking"),
                   "a test that winds the tyres past the knee (declared with [tyre_stiffening])"),
    "inertia": (("mass-release-1", "mass-release-2"),
                "the axle mode frequencies against the stiffness: needs known gauge gains"),
    "T_M": (("mass-release-2",), "whether and where the release crosses the lash (the static "
            "level alone goes into the gauge offsets, which are fitted)"),
    "gains": (("mass-release-1", "mass-release-2"),
              "the load step (static twist) against the stiffness seen in the frequencies, "
              "at the file's inertias"),
}
# inertias, stiffnesses and damping times s with lashes over s move every part by 1/s: a gain
# times s reads the same, so gains fitted to twist readings carry the file's inertia error
GAIN_SCALE_WARNING = (
    "gain.*: the gains, with the stiffnesses and damping, take their scale from the start "
    "file's inertias (all of them times s leave every twist reading the same with the gains "
    "times s): they are as accurate as the hub, torsion-bar and flywheel inertias there")

FRICTION_KEY = "friction.torque_nm"
# a rocking test's state at the hands-off, fitted with the model (not a parameter-file value)
STATE_PREFIX = "state."
STATE_GROUP = "state"
STATE_BOUND = 20.0  # in units of the anchor's amplitude scale (a full measured range each)
DEFAULT_FRICTION = {"coordinate": "flywheel", "torque_nm": 1.0, "stiction_torque_nm": 1.3}
STICTION_RATIO = 1.3  # stiction / Coulomb kept from the start file (this when it has none)
ARRAY_SECTIONS = ("friction", "extra_clearance")
# the lashes of the core file -> their clearance (extra clearances: lash_clearance)
LASH_CLEARANCE = {"clearance.parking_pawl_lash_m": "parking_pawl",
                  "clearance.final_drive_lash_deg": "final_drive"}
EXTRA_LASH = "extra_clearance.{name}.lash_deg"
# optional keys (twin.model.paramfile.OPTIONAL_KEYS) -> the shared key giving their start value
FALLBACK = {"inertia.hub_left_kgm2": "inertia.hub_kgm2",
            "inertia.hub_right_kgm2": "inertia.hub_kgm2"}


@dataclass(frozen=True)
class FreeParameter:
    """One fitted value: name, group, start and bounds; ``log``: fitted as log(value)."""

    name: str
    group: str
    start: float
    lower: float
    upper: float
    log: bool = True

    @property
    def is_gain(self) -> bool:
        return self.name.startswith("gain.")

    def to_u(self, value: float) -> float:
        return math.log(value) if self.log else value

    def from_u(self, u: float) -> float:
        return math.exp(u) if self.log else u


def group_of(name: str) -> str:
    for g, names in GROUPS.items():
        if name in names:
            return g
    if lash_clearance(name) is not None:
        return "lash"
    return name.split(".", 1)[0]


def lash_clearance(name: str) -> str | None:
    """The clearance a lash parameter sizes (None: ``name`` is not a lash)."""
    if name in LASH_CLEARANCE:
        return LASH_CLEARANCE[name]
    parts = name.split(".")
    if len(parts) == 3 and parts[0] == "extra_clearance" and parts[2] == "lash_deg":
        return parts[1]
    return None


def _extra_name(item: dict[str, Any]) -> str:
    return str(item.get("name") or f"{item.get('shaft')}_lash")


def extra_lashes(doc: dict[str, Any]) -> tuple[str, ...]:
    """The lash parameters of a document's ``[[extra_clearance]]`` tables."""
    return tuple(EXTRA_LASH.format(name=_extra_name(c)) for c in doc.get("extra_clearance", ()))


def expand(free: list[str], doc: dict[str, Any] | None = None) -> list[str]:
    """Group names and single parameter names -> parameter names (order kept, no repeats).
    With the start document, ``lash`` also takes its extra clearances' lashes."""
    out: list[str] = []
    for item in free:
        names = GROUPS.get(item)
        if item == "lash" and doc is not None:
            names = (*GROUPS["lash"], *extra_lashes(doc))
        if names is None:
            if "." not in item:
                raise IdentifyError(f"--free {item!r}: not a group ({', '.join(GROUPS)}) nor a "
                                    "dotted parameter-file key")
            names = (item,)
        out += [n for n in names if n not in out]
    return out


def default_frictions(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The friction a document without ``[[friction]]`` is fitted with: on the flywheel, or on
    each flywheel half when the file splits the set (``stiffness.flywheel_shaft_nm_per_rad``)."""
    if "flywheel_shaft_nm_per_rad" not in doc.get("stiffness", {}):
        return [dict(DEFAULT_FRICTION)]
    return [dict(DEFAULT_FRICTION), {**DEFAULT_FRICTION, "coordinate": "flywheel_right"}]


def file_value(doc: dict[str, Any], name: str, source: str) -> float:
    """The start value of a model parameter in a parameter-file document."""
    if name == FRICTION_KEY:
        fr = doc.get("friction") or default_frictions(doc)
        return float(fr[0]["torque_nm"])
    if name.startswith("extra_clearance."):
        return float(_extra_table(doc, name, source)["lash_deg"])
    *path, key = name.split(".")
    table: Any = doc
    for part in path:
        table = table.get(part) if isinstance(table, dict) else None
    if isinstance(table, dict) and key not in table and name in FALLBACK:
        return file_value(doc, FALLBACK[name], source)
    if not isinstance(table, dict) or key not in table:
        raise IdentifyError(f"--free {name}: not a key of the parameter file {source}")
    return float(table[key])


def _extra_table(doc: dict[str, Any], name: str, source: str) -> dict[str, Any]:
    """The ``[[extra_clearance]]`` table of ``extra_clearance.<name>.lash_deg``."""
    clearance = lash_clearance(name)
    for item in doc.get("extra_clearance", ()):
        if clearance is not None and _extra_name(item) == clearance:
            return item
    raise IdentifyError(f"--free {name}: the parameter file {source or '(start)'} declares no "
                        f"[[extra_clearance]] named {clearance!r} with a lash_deg")


def split_held(doc: dict[str, Any], held: dict[str, float], free: list[str], source: str
               ) -> tuple[dict[str, Any], dict[str, float]]:
    """``--set``: values known from elsewhere (CAD, a torsion test, a dial-gauge lash check, a
    shunt calibration) held through the fit. Returns the start document with the held model
    values set and the held gauge gains (channel -> mV/rad). Raises :class:`IdentifyError`
    naming the key: not a key of ``source`` nor a gain, not finite (or not positive, for a
    model value), or also in ``free``."""
    fitted = set(expand(free, doc))
    model: dict[str, float] = {}
    gains: dict[str, float] = {}
    for name, v in held.items():
        if name in fitted:
            raise IdentifyError(f"--set {name}: also free (--free); a value is held or fitted")
        if name.startswith("gain."):
            if name not in GROUPS["gains"]:
                raise IdentifyError(f"--set {name}: no such gauge; the gains are "
                                    f"{', '.join(GROUPS['gains'])}")
            if not (math.isfinite(v) and v != 0):
                raise IdentifyError(f"--set {name}={v:g}: a gain must be finite and non-zero")
            gains[name.split(".", 1)[1]] = float(v)
            continue
        try:
            file_value(doc, name, source)
        except IdentifyError as exc:
            raise IdentifyError(f"--set {name}: not a key of the parameter file {source} nor "
                                "a gain (gain.<channel>)") from exc
        if not (math.isfinite(v) and v > 0):
            raise IdentifyError(f"--set {name}={v:g}: must be finite and > 0")
        model[name] = float(v)
    return with_values(doc, model), gains


def state_name(recording: int, j: int) -> str:
    """The name of a rocking test's state value ``j`` (recording index in the fit's data)."""
    return f"{STATE_PREFIX}{recording}.{j}"


def state_values(values: dict[str, float], recording: int, n: int) -> FloatArray:
    """A rocking test's state values (n,) from a value set (0 where absent: the anchor)."""
    return np.array([values.get(state_name(recording, j), 0.0) for j in range(n)])


def with_values(doc: dict[str, Any], values: dict[str, float]) -> dict[str, Any]:
    """A copy of a parameter-file document with the model parameters of ``values`` set."""
    out = copy.deepcopy(doc)
    for name, v in values.items():
        if name.startswith(("gain.", STATE_PREFIX)):
            continue
        if name == FRICTION_KEY:
            frs = out.get("friction") or default_frictions(out)
            base = float(frs[0]["torque_nm"]) or 1.0
            new = []
            for fr in frs:
                f = dict(fr)
                t_nm = float(f["torque_nm"])
                ratio = (float(f.get("stiction_torque_nm") or t_nm) / t_nm if t_nm > 0
                         else STICTION_RATIO)
                f["torque_nm"] = float(f["torque_nm"]) * v / base
                f["stiction_torque_nm"] = f["torque_nm"] * ratio
                new.append(f)
            out["friction"] = new
            continue
        if name.startswith("extra_clearance."):
            _extra_table(out, name, "")["lash_deg"] = float(v)
            continue
        *path, key = name.split(".")
        table: Any = out
        for part in path:
            table = table[part]
        table[key] = float(v)
    return out


def without_friction(doc: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(doc)
    out.pop("friction", None)
    return out


def dump_params(doc: dict[str, Any], header: str = "") -> str:
    """TOML text of a rig parameter document, arrays of tables (``[[friction]]``) included."""
    plain = {k: v for k, v in doc.items() if k not in ARRAY_SECTIONS}
    text = header + dump_toml(plain)
    for sec in ARRAY_SECTIONS:
        for item in doc.get(sec, ()):
            text += f"\n[[{sec}]]\n" + dump_toml(item)
    return text


def write_params(path: Path, doc: dict[str, Any], header: str = "") -> Path:
    try:
        path.write_text(dump_params(doc, header), encoding="utf-8")
    except OSError as exc:
        raise IdentifyError(f"{path}: cannot write the parameter file: {exc.strerror}") from exc
    return path
