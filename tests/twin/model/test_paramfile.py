"""Parameter file loading: the shipped file loads; every bad file names the file and the key."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from twin.errors import ParameterError
from twin.model.paramfile import (
    DEFAULT_RIG_PARAMS,
    OPTIONAL_KEYS,
    RigOptions,
    RigParams,
    file_keys,
)
from twin.model.rig import load_rig_params

SHIPPED = DEFAULT_RIG_PARAMS.read_text(encoding="utf-8")


def _edit(tmp_path: Path, key: str, new_line: str | None) -> Path:
    """Copy of the shipped file with the line of ``key`` replaced (None: removed)."""
    pattern = re.compile(rf"^{re.escape(key)}\s*=.*$", flags=re.MULTILINE)
    assert pattern.search(SHIPPED), key
    text = pattern.sub("" if new_line is None else new_line, SHIPPED, count=1)
    f = tmp_path / "bad_rig.toml"
    f.write_text(text, encoding="utf-8")
    return f


def _error(path: Path) -> str:
    with pytest.raises(ParameterError) as exc:
        load_rig_params(path)
    return str(exc.value)


def test_shipped_file_loads_and_is_frozen() -> None:
    p = load_rig_params()
    assert p.source_path == str(DEFAULT_RIG_PARAMS)
    assert p.stiffness_parking_pawl_n_per_m == 2e8
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.inertia_hub_kgm2 = 1.0  # type: ignore[misc]


def test_every_key_has_units_and_a_source_comment() -> None:
    lines = [ln for ln in SHIPPED.splitlines() if re.match(r"^\w+\s*=", ln)]
    n_keys = sum(len(v) for v in file_keys().values())
    n_optional = sum(len(v) for v in OPTIONAL_KEYS.values())
    assert len(lines) == n_keys == len(dataclasses.fields(RigParams)) - 2 - n_optional
    for ln in lines:
        assert "#" in ln and len(ln.split("#", 1)[1].strip()) > 10, ln
        key = ln.split("=")[0].strip()
        assert re.search(r"_(kgm2|n_per_m|nm_per_rad|nms_per_rad|ns_per_m|m|deg|kg|m_per_s2)$",
                         key) or key == "final_drive_ratio", key  # fmt: skip


def test_missing_key(tmp_path: Path) -> None:
    f = _edit(tmp_path, "hub_kgm2", None)
    msg = _error(f)
    assert str(f) in msg and "inertia.hub_kgm2" in msg and "missing" in msg


def test_negative_inertia(tmp_path: Path) -> None:
    f = _edit(tmp_path, "fd_ring_kgm2", "fd_ring_kgm2 = -0.06")
    msg = _error(f)
    assert str(f) in msg and "inertia.fd_ring_kgm2" in msg and "positive" in msg


@pytest.mark.parametrize(
    ("key", "line"),
    [
        ("final_drive_lash_deg", "final_drive_lash_deg = 45.0"),
        ("final_drive_lash_deg", "final_drive_lash_deg = 0.0"),
        ("parking_pawl_lash_m", "parking_pawl_lash_m = -3.8e-3"),
        ("parking_pawl_lash_m", "parking_pawl_lash_m = 3.8"),
    ],
)
def test_bad_lash(tmp_path: Path, key: str, line: str) -> None:
    f = _edit(tmp_path, key, line)
    msg = _error(f)
    assert str(f) in msg and f"clearance.{key}" in msg and "lash" in msg


def test_toml_syntax_error(tmp_path: Path) -> None:
    f = _edit(tmp_path, "tyre_kgm2", "tyre_kgm2 = 0.6.0   # typo")
    with pytest.raises(ParameterError) as exc:
        load_rig_params(f)
    msg = str(exc.value)
    assert str(f) in msg and "not valid TOML" in msg and "tyre_kgm2" in msg
    assert exc.value.__cause__ is not None  # the tomllib error is chained


def test_wrong_type(tmp_path: Path) -> None:
    f = _edit(tmp_path, "tyre_nm_per_rad", 'tyre_nm_per_rad = "stiff"')
    msg = _error(f)
    assert str(f) in msg and "stiffness.tyre_nm_per_rad" in msg and "number" in msg
    f = _edit(tmp_path, "g_m_per_s2", "g_m_per_s2 = true")
    assert "load.g_m_per_s2" in _error(f)


def test_unknown_key_and_section(tmp_path: Path) -> None:
    f = _edit(tmp_path, "tyre_kgm2", "tyre_kgm2 = 0.6\ntyer_kgm2 = 0.6")
    msg = _error(f)
    assert str(f) in msg and "unknown key inertia.tyer_kgm2" in msg
    f = tmp_path / "extra.toml"
    f.write_text(SHIPPED + "\n[colour]\nred = 1\n", encoding="utf-8")
    assert "unknown section [colour]" in _error(f)


def test_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "nope.toml"
    msg = _error(f)
    assert str(f) in msg and "cannot read" in msg


def test_zero_damping_is_allowed_negative_is_not(tmp_path: Path) -> None:
    load_rig_params(_edit(tmp_path, "axle_nms_per_rad", "axle_nms_per_rad = 0.0"))
    msg = _error(_edit(tmp_path, "axle_nms_per_rad", "axle_nms_per_rad = -1.0"))
    assert "damping.axle_nms_per_rad" in msg


# -- physically absurd values (issue 15 §4): refused with the key named --------------------


@pytest.mark.parametrize(("key", "line", "expect"), [
    ("output_shaft_kgm2", "output_shaft_kgm2 = 1e-30", "inertia.output_shaft_kgm2 = 1e-30"),
    ("output_shaft_nm_per_rad", "output_shaft_nm_per_rad = 1e300",
     "stiffness.output_shaft_nm_per_rad = 1e+300"),
    ("parking_pawl_n_per_m", "parking_pawl_n_per_m = 1.0", "stiffness.parking_pawl_n_per_m"),
    ("tyre_nms_per_rad", "tyre_nms_per_rad = 1e9", "damping.tyre_nms_per_rad"),
    ("tyre_radius_m", "tyre_radius_m = 30.0", "geometry.tyre_radius_m"),
    ("g_m_per_s2", "g_m_per_s2 = 1e-3", "load.g_m_per_s2"),
])
def test_value_outside_the_physical_range(tmp_path: Path, key: str, line: str,
                                          expect: str) -> None:
    msg = _error(_edit(tmp_path, key, line))
    assert expect in msg and "outside the physical range" in msg


def test_in_range_values_whose_mode_is_above_50_khz_name_the_part(tmp_path: Path) -> None:
    # 1e-6 kg m2 is in range, but between 45 and 60 kN m/rad shafts it rings at 51.6 kHz
    msg = _error(_edit(tmp_path, "output_shaft_kgm2", "output_shaft_kgm2 = 1e-6"))
    assert "natural frequency 5.16e+04 Hz is above 50000 Hz" in msg
    assert "'output_shaft'" in msg


def test_shipped_models_lie_inside_the_mode_range() -> None:
    from twin.model.paramfile import MODE_RANGE_HZ, check_natural_frequencies
    from twin.powertrain.detailed import load_detailed_params
    from twin.powertrain.models import get_model

    load_detailed_params()  # checks its three rigid-body modes and the rest
    rig = get_model("rig")
    f = check_natural_frequencies(rig, (1, 1), 0, "rig")
    assert MODE_RANGE_HZ[0] < f[0] and f[-1] < MODE_RANGE_HZ[1]
    with pytest.raises(ParameterError, match=r"0 mode\(s\) below 0\.01 Hz where the model has 1"):
        check_natural_frequencies(rig, (1, 1), 1, "rig")


def test_at_powertrain_file_ranges(tmp_path: Path) -> None:
    from twin.powertrain.reduced import DEFAULT_AT_PARAMS, load_powertrain_params

    text = DEFAULT_AT_PARAMS.read_text(encoding="utf-8")
    bad = tmp_path / "at.toml"
    bad.write_text(re.sub(r"(?m)^turbine_kgm2\s*=\s*\S+", "turbine_kgm2 = 1e6", text, count=1),
                   encoding="utf-8")
    with pytest.raises(ParameterError,
                       match=r"inertia\.turbine_kgm2 = 1000000\.0: outside the physical range"):
        load_powertrain_params(bad)


def test_non_utf8_file(tmp_path: Path) -> None:
    f = tmp_path / "rig.toml"
    f.write_bytes(SHIPPED.encode("utf-8") + b"\n# \xff\n")
    assert "not a UTF-8 text file" in _error(f) and str(f) in _error(f)


_OPTIONS = """
[[friction]]
coordinate = "tyre_left"
torque_nm = 2.0
stiction_torque_nm = 2.5

[[friction]]
name = "clutch"
coordinate = "hub_right"
relative_to = "tyre_right"
torque_nm = 1.0

[[extra_clearance]]
shaft = "axle_left"
lash_deg = 0.3

[tyre_stiffening]
breakpoint_rad = 0.004
extra_stiffness_nm_per_rad = 16000.0
"""


def _with_options(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "rig_options.toml"
    f.write_text(SHIPPED + text, encoding="utf-8")
    return f


def test_optional_sections_are_off_by_default_and_load_when_declared(tmp_path: Path) -> None:
    assert load_rig_params().options == RigOptions()
    o = load_rig_params(_with_options(tmp_path, _OPTIONS)).options
    assert [(f.name, f.coordinate, f.relative_to, f.torque_nm, f.stiction_torque_nm)
            for f in o.frictions] == [("friction_tyre_left", "tyre_left", None, 2.0, 2.5),
                                      ("clutch", "hub_right", "tyre_right", 1.0, 1.0)]
    assert [(c.name, c.shaft, c.lash_deg) for c in o.extra_clearances] == [
        ("axle_left_lash", "axle_left", 0.3)]
    assert o.tyre_stiffening is not None and o.tyre_stiffening.breakpoint_rad == 0.004
    part = load_rig_params(_with_options(tmp_path, _OPTIONS.replace(
        "lash_deg = 0.3", 'name = "spline_left"\nlash_deg = 0.3\nstiffness_nm_per_rad = 3e5\n'
        "inertia_kgm2 = 0.004"))).options.extra_clearances[0]
    assert (part.name, part.stiffness_nm_per_rad, part.inertia_kgm2) == ("spline_left", 3e5,
                                                                         0.004)
    assert part.has_part and not o.extra_clearances[0].has_part


@pytest.mark.parametrize(("edit", "key", "problem"), [
    (("torque_nm = 2.0", "torque_nm = 3.0"), "friction[0].stiction_torque_nm", "<="),
    (("torque_nm = 2.0", "torque_nm = true"), "friction[0].torque_nm", "number"),
    (("torque_nm = 2.0", "torque_nm = -2.0"), "friction[0].torque_nm", ">= 0"),
    (('coordinate = "tyre_left"', 'coordinate = "tyre_lfet"'), "friction[0].coordinate",
     "not a coordinate"),
    (('relative_to = "tyre_right"', 'relative_to = "tyre_rihgt"'), "friction[1].relative_to",
     "not a coordinate"),
    (("lash_deg = 0.3", "lash_deg = -0.3"), "extra_clearance[0].lash_deg", "lash"),
    (('shaft = "axle_left"', 'shaft = "axel_left"'), "extra_clearance[0].shaft", "not one of"),
    (("breakpoint_rad = 0.004", "breakpoint_rad = 0.0"), "tyre_stiffening.breakpoint_rad",
     "(0, 0.5]"),
    (("extra_stiffness_nm_per_rad = 16000.0", "extra_stiffness_nm_per_rad = 1e30"),
     "tyre_stiffening.extra_stiffness_nm_per_rad", "physical range"),
    (("lash_deg = 0.3", "lash_deg = 0.3\nspline = 1"), "extra_clearance[0].spline", "unknown"),
    (("lash_deg = 0.3", "lash_deg = 0.3\nstiffness_nm_per_rad = 3e5"),
     "extra_clearance[0].inertia_kgm2", "needs both"),
    (("lash_deg = 0.3", "lash_deg = 0.3\nstiffness_nm_per_rad = 3e5\ninertia_kgm2 = 0.0"),
     "extra_clearance[0].inertia_kgm2", "positive"),
    (("lash_deg = 0.3", "lash_deg = 0.3\nstiffness_nm_per_rad = 1e30\ninertia_kgm2 = 0.004"),
     "extra_clearance[0].stiffness_nm_per_rad", "physical range"),
])
def test_bad_optional_sections_name_the_key(tmp_path: Path, edit: tuple[str, str], key: str,
                                            problem: str) -> None:
    old, new = edit
    assert old in _OPTIONS
    f = _with_options(tmp_path, _OPTIONS.replace(old, new, 1))
    msg = _error(f)
    assert str(f) in msg and key in msg and problem in msg, msg
