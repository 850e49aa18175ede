"""Structure a rig may have beyond the paper's: pieces added to a rig parameter document.

The shipped ``rig.toml`` is the paper's rig: one rigid flywheel set for both locomotive wheels,
solid half-shafts, a linear tyre. A user's rig (or the emulator's plant) can differ in
structure, which no fitted number makes up for. Each piece here declares one such difference at
a typical value, for ``rigtwin identify`` to start from (and fit where a test informs it):

- ``split-rollers``: the two wheels' rollers turn independently: the flywheel set is split by a
  soft shaft (``stiffness.flywheel_shaft_nm_per_rad``), giving two first modes 0.06 Hz apart;
- ``splines``: splined half-shafts: each spline a clearance of its own between the side gear
  and the gauged axle (``[[extra_clearance]]``: a 30-tooth side-gear spline, 0.45 deg of lash,
  3e5 N m/rad in contact, 0.004 kg m2 of side gear and shaft end), so the gauge reads the axle's
  elastic twist alone;
- ``stiffening-tyre``: a tyre 60 % stiffer past 0.23 deg of wind-up (``[tyre_stiffening]``),
  which a 20 kg release or a rocking test reaches and a 5 kg release does not.

:data:`STRUCTURES` is the registry (name -> hook); :func:`with_structure` applies pieces to a
document. Pure: no I/O.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

from twin.errors import ModelError

FLYWHEEL_SHAFT_NM_PER_RAD = 10.0  # soft: the two rollers' first modes stay 0.06 Hz apart
SPLINE = {"lash_deg": 0.45, "stiffness_nm_per_rad": 3.0e5, "inertia_kgm2": 0.004}
TYRE_STIFFENING = {"breakpoint_rad": 0.004, "extra_stiffness_nm_per_rad": 8000.0}
SIDES = ("left", "right")


def _split_rollers(doc: dict[str, Any]) -> None:
    doc.setdefault("stiffness", {}).setdefault("flywheel_shaft_nm_per_rad",
                                               FLYWHEEL_SHAFT_NM_PER_RAD)


def _splines(doc: dict[str, Any]) -> None:
    have = {c.get("name") for c in doc.get("extra_clearance", ())}
    doc.setdefault("extra_clearance", []).extend(
        {"name": f"spline_{side}", "shaft": f"axle_{side}", **SPLINE}
        for side in SIDES if f"spline_{side}" not in have)


def _stiffening_tyre(doc: dict[str, Any]) -> None:
    doc.setdefault("tyre_stiffening", dict(TYRE_STIFFENING))


#: structure piece -> the hook that declares it in a document (in place)
STRUCTURES: dict[str, Callable[[dict[str, Any]], None]] = {
    "split-rollers": _split_rollers,
    "splines": _splines,
    "stiffening-tyre": _stiffening_tyre,
}


def with_structure(doc: dict[str, Any], pieces: Sequence[str]) -> dict[str, Any]:
    """A copy of the rig parameter document ``doc`` with the structure ``pieces`` declared
    (names of :data:`STRUCTURES`, in any order; a piece the document already declares is kept as
    it is). Raises :class:`~twin.errors.ModelError` naming an unknown piece."""
    unknown = [p for p in pieces if p not in STRUCTURES]
    if unknown:
        raise ModelError(f"structure {', '.join(map(repr, unknown))}: not one of "
                         f"{', '.join(STRUCTURES)}")
    out = copy.deepcopy(doc)
    for piece in dict.fromkeys(pieces):
        STRUCTURES[piece](out)
    return out
