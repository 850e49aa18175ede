"""The twin of the shipped recordings' rig, identified from its experiment I.

The three shipped recordings are of one emulated rig (seed 1), so a parameter file identified
from ``mass-release-1.mcap`` is that rig's twin for the others: what a test engineer does with
``rigtwin identify`` before replaying or running live. The flywheel set is split (the plant
has one roller per side); friction, damping, the axle and tyre stiffnesses and the hub inertia
are fitted, the output shaft's stiffness held: with load-step gains experiment I fixes only its
gain over its stiffness (bench D).
"""

from __future__ import annotations

from pathlib import Path

from twin.analysis.measured import load_measured
from twin.identify.fit import identified_header, identify
from twin.identify.params import write_params
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml
from twin.model.structure import with_structure

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"
FREE = ["friction", "damping", "stiffness.axle_left_nm_per_rad",
        "stiffness.axle_right_nm_per_rad", "stiffness.tyre_nm_per_rad", "inertia.hub_kgm2"]


def independent_rollers(path: Path) -> Path:
    """The shipped parameters with the flywheel set split by a soft shaft (the emulator's plant
    has one roller per side): ``rigtwin model params --with split-rollers``."""
    return write_params(path, with_structure(read_toml(DEFAULT_RIG_PARAMS), ["split-rollers"]))


def identified_params(directory: Path) -> Path:
    """Identify the shipped experiment I into ``directory`` (a few seconds); the file's path."""
    start = independent_rollers(directory / "split.toml")
    res = identify([load_measured(RECORDINGS / "mass-release-1.mcap")], start, FREE)
    out = directory / "identified.toml"
    write_params(out, res.document, identified_header(res, str(start)))
    return out
