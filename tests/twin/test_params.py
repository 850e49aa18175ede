"""Parameter file loading: the shipped file loads; every bad file names the file and the key."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from twin.errors import ParameterError
from twin.params import DEFAULT_RIG_PARAMS, RigParams, file_keys, load_rig_params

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
    assert len(lines) == n_keys == len(dataclasses.fields(RigParams)) - 1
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
