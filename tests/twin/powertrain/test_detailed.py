"""The detailed 26-DOF AT powertrain (paper 4.3-4.4): structure, table 2, parameters, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rigtwin.commands import modes as modes_cmd
from twin.errors import ModelError, ParameterError
from twin.model.modal import modal_analysis
from twin.model.system import System
from twin.powertrain.constraints import expand
from twin.powertrain.detailed import DETAILED_DOFS, build, build_detailed, load_detailed_params
from twin.powertrain.detailed_params import DEFAULT_DETAILED_PARAMS, DetailedParams
from twin.powertrain.models import get_model

# Table 2 rows (the coordinate each stands for) and the detailed-model columns of the paper.
ROWS = ("turbine", "clutch_drum", "forward_sun", "ring_gear", "upper_uj", "fd_pinion", "fd_ring",
        "hub_right", "hub_left", "tyre_left")  # fmt: skip
TABLE2 = {
    "shuffle": (6.54, (1.00, 1.00, 0.97, 0.66, 0.64, 0.61, 0.18, 0.05, 0.05, -0.01)),
    "axle left": (32.3, (-0.19, -0.09, -0.03, -0.02, 0.07, 0.18, 0.06, 0.24, 1.00, 0.00)),
    "axle right": (33.2, (-0.13, -0.05, -0.01, 0.00, 0.06, 0.13, 0.04, 1.00, -0.25, 0.00)),
    "trans+driveline I": (142.0, (-0.08, 0.80, 1.00, 0.69, 0.84, 1.00, 0.29, -0.01, 0.0, 0.0)),
    "trans+driveline II": (250.0, (0.02, -0.54, -0.30, -0.18, 0.37, 1.00, 0.30, 0.0, 0.0, 0.0)),
    "transmission II": (532.0, (0.00, -0.35, 1.00, 0.74, 0.39, -0.16, -0.06, 0.0, 0.0, 0.0)),
    "propshaft I": (1404.0, (0.00, 0.00, -0.09, -0.04, 1.00, 0.07, -0.04, 0.0, 0.0, 0.0)),
    "propshaft II": (1759.0, (0.00, 0.00, 0.06, 0.01, -0.83, 1.00, -0.22, 0.0, 0.0, 0.0)),
    "transmission III": (2503.0, (0.00, -0.01, 1.00, -0.50, 0.13, -0.01, 0.00, 0.0, 0.0, 0.0)),
}
TRANSMISSION = {"clutch_drum", "c1_hub", "c24_hub", "c3_drum", "forward_sun", "short_pinion",
                "long_pinion", "rear_sun", "carrier", "ring_gear"}  # fmt: skip
PROPSHAFT = {"upper_uj", "propshaft_1", "propshaft_2", "propshaft_3", "propshaft_4", "fd_pinion"}
# Where the kinetic energy of each mode must mostly sit (the paper's mode names).
CHARACTER = {
    "shuffle": TRANSMISSION | {"turbine"},
    "axle left": {"hub_left"},
    "axle right": {"hub_right"},
    "trans+driveline I": TRANSMISSION | PROPSHAFT | {"fd_ring"},
    "trans+driveline II": TRANSMISSION | PROPSHAFT | {"fd_ring"},
    "transmission II": TRANSMISSION,
    "propshaft I": PROPSHAFT,
    "propshaft II": PROPSHAFT,
    "transmission III": TRANSMISSION,
}


@pytest.fixture(scope="module")
def params() -> DetailedParams:
    return load_detailed_params()


@pytest.fixture(scope="module")
def second(params: DetailedParams) -> System:
    return build_detailed(params, gear=2, spiders_grounded=True)


def _full_modes(system: System) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(Hz, full shape, full kinetic energy) of each elastic mode."""
    out = []
    j = np.diag(system.inertia_kgm2)
    assert system.reduction is not None
    t = system.reduction.transform
    for m in modal_analysis(system, ()).modes:
        if m.rigid:
            continue
        q = np.array(m.shape)
        ke_reduced = j * q**2
        ke_full = t @ (ke_reduced / np.maximum(t.sum(axis=0), 1))  # split joined energy evenly
        out.append((m.frequency_hz, expand(system, q), ke_full))
    return out


def test_unconstrained_model_has_26_coordinates_and_three_rigid_modes(
    params: DetailedParams,
) -> None:
    """Open clutches: turbine + drum turn alone (1) and the planetary set has two freedoms (2);
    the differential action is held by the flywheel shaft."""
    free = build_detailed(params, gear=None, spiders_grounded=False)
    assert free.n_dof == 26 and free.dof_names == DETAILED_DOFS
    r = modal_analysis(free, ())
    assert sum(m.rigid for m in r.modes) == 3
    k = free.stiffness_nm_per_rad
    np.testing.assert_allclose(k, k.T, rtol=0, atol=1e-12 * np.abs(k).max())
    assert np.linalg.eigvalsh(k).min() > -1e-9 * np.abs(k).max()


def test_second_gear_one_zero_and_21_elastic_modes(second: System) -> None:
    assert second.n_dof == 22
    r = modal_analysis(second, ())
    assert [m.rigid for m in r.modes].count(True) == 1
    assert sum(m.frequency_hz > 1.0 for m in r.modes) == 21


@pytest.mark.parametrize("gear", [1, 2, 3, 4])
def test_every_gear_has_one_rigid_mode_also_with_the_differential_free(
    params: DetailedParams, gear: int
) -> None:
    for grounded, n in ((True, 22), (False, 24)):
        s = build_detailed(params, gear=gear, spiders_grounded=grounded)
        assert s.n_dof == n
        assert sum(m.rigid for m in modal_analysis(s, ()).modes) == 1


def test_rigid_body_mode_reads_like_table2(second: System, params: DetailedParams) -> None:
    rigid = next(m for m in modal_analysis(second, ()).modes if m.rigid)
    theta = expand(second, np.array(rigid.shape))
    row = {n: theta[DETAILED_DOFS.index(n)] / theta[0] for n in ROWS}
    fs, rs, r = (params.geometry_forward_sun_radius_m, params.geometry_rear_sun_radius_m,
                 params.geometry_ring_gear_radius_m)  # fmt: skip
    i2 = r * (fs + rs) / (fs * (r + rs))
    assert row["clutch_drum"] == pytest.approx(1.0) and row["forward_sun"] == pytest.approx(1.0)
    assert row["ring_gear"] == pytest.approx(1 / i2) and row["fd_pinion"] == pytest.approx(1 / i2)
    wheel = 1 / (i2 * params.geometry_final_drive_ratio)
    for n in ("fd_ring", "hub_left", "hub_right", "tyre_left"):
        assert row[n] == pytest.approx(wheel)
    assert wheel == pytest.approx(0.20, abs=0.005)  # table 2 rigid-body column


@pytest.mark.parametrize("mode", list(TABLE2))
def test_table2_frequency_within_3_percent_with_the_same_character(
    second: System, mode: str
) -> None:
    f_ref, ref = TABLE2[mode]
    ref_v = np.array(ref)
    rows = [DETAILED_DOFS.index(n) for n in ROWS]
    mask = np.array([n in CHARACTER[mode] for n in DETAILED_DOFS])
    found = []
    for hz, theta, ke in _full_modes(second):
        if abs(hz / f_ref - 1) > 0.03:
            continue
        sub = theta[rows] / theta[rows][np.argmax(np.abs(theta[rows]))]
        mac = (sub @ ref_v) ** 2 / ((sub @ sub) * (ref_v @ ref_v))
        sub = sub if sub @ ref_v >= 0 else -sub
        share = ke[mask].sum() / ke.sum()
        found.append((hz, mac, share, sub))
    assert found, f"no model mode within 3 % of {f_ref} Hz"
    hz, mac, share, sub = max(found, key=lambda x: x[1])
    assert mac >= 0.8, f"{mode}: best shape correlation {mac:.2f} at {hz:.1f} Hz"
    assert share >= 0.5, f"{mode}: only {share:.0%} of the kinetic energy in its parts"
    # the model's largest entry is on a row the paper prints among the leading ones (>= 0.8)
    assert abs(ref_v[np.argmax(np.abs(sub))]) >= 0.8, (mode, sub.round(2))
    # every entry the paper prints at |x| >= 0.3 has the same sign in the model
    big = np.abs(ref_v) >= 0.3
    assert np.all(np.sign(sub[big]) == np.sign(ref_v[big])), (mode, sub.round(2))


def test_shuffle_turbine_leads_and_the_vehicle_stands(second: System) -> None:
    hz, theta, _ = _full_modes(second)[0]
    assert hz == pytest.approx(6.54, rel=0.03)
    d = {n: theta[DETAILED_DOFS.index(n)] / theta[0] for n in ROWS}
    assert abs(d["tyre_left"]) < 0.03 and 0 < d["hub_left"] < 0.1
    assert d["fd_ring"] == pytest.approx(0.18, abs=0.03)


def test_parameters_validated_with_file_and_key(tmp_path: Path) -> None:
    text = DEFAULT_DETAILED_PARAMS.read_text(encoding="utf-8")

    def write(t: str) -> Path:
        f = tmp_path / "p.toml"
        f.write_text(t, encoding="utf-8")
        return f

    cases = [
        (text.replace("turbine_kgm2 =", "turbine_kgm2_typo ="), "inertia.turbine_kgm2"),
        (text.replace("[geometry]", "[geometry]\ncolour_m = 1.0"), "geometry.colour_m"),
        (text.replace("hypoid_mesh_n_per_m = ", "hypoid_mesh_n_per_m = -"),
         "stiffness.hypoid_mesh_n_per_m"),
        (text.replace("planet_branches_count = 3", "planet_branches_count = 2.5"),
         "geometry.planet_branches_count"),
        (text.replace("ring_gear_radius_m = 0.0700", "ring_gear_radius_m = 0.08"),
         "geometry.ring_gear_radius_m"),
        (text.replace("flywheel_radius_m = 0.45", 'flywheel_radius_m = "big"'),
         "geometry.flywheel_radius_m"),
    ]  # fmt: skip
    for bad, key in cases:
        with pytest.raises(ParameterError) as info:
            load_detailed_params(write(bad))
        assert str(tmp_path / "p.toml") in str(info.value) and key in str(info.value)
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_detailed_params(write(text + "\nbroken = = 1\n"))
    with pytest.raises(ParameterError, match="cannot read"):
        load_detailed_params(tmp_path / "missing.toml")


def test_every_shipped_value_carries_a_source_comment() -> None:
    for line in DEFAULT_DETAILED_PARAMS.read_text(encoding="utf-8").splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            assert "#" in line and line.split("#", 1)[1].strip(), line


def test_registry_and_options() -> None:
    s = get_model("at-detailed", gear=4)
    assert s.n_dof == 22 and s.gear == 4
    assert build(None, spiders_grounded=False).n_dof == 24
    with pytest.raises(ModelError, match="gear"):
        build(None, gear=5)
    with pytest.raises(ModelError, match="unknown option"):
        build(None, with_bar=False)


def test_cli_modes_at_detailed_gear(capsys: pytest.CaptureFixture[str]) -> None:
    assert modes_cmd.main(["--model", "at-detailed", "--gear", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    ref = modal_analysis(get_model("at-detailed", gear=1), ())
    assert [m["frequency_hz"] for m in doc["modes"]] == pytest.approx(list(ref.frequencies_hz))
    assert len(doc["modes"]) == 22 and doc["contact_state"] == {}
    assert doc["modes"][0]["frequency_hz"] == 0.0
    # a different gear changes the modes; the table names the joined coordinate
    assert modes_cmd.main(["--model", "at-detailed", "--gear", "3"]) == 0
    out = capsys.readouterr().out
    assert "clutch_drum+c1_hub+c24_hub" in out and "rigid body" in out
    assert modes_cmd.main(["--model", "at-detailed", "--spiders-free", "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["modes"]) == 24
    assert modes_cmd.main(["--model", "rig", "--gear", "2"]) == 1
    assert "gear" in capsys.readouterr().err


def test_cli_modes_passes_gear_to_the_reduced_model(capsys: pytest.CaptureFixture[str]) -> None:
    """``--gear`` reaches the at-powertrain builder too (its ratio changes the modes)."""
    for gear in (1, 4):
        assert modes_cmd.main(["--model", "at-powertrain", "--gear", str(gear), "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        ref = modal_analysis(get_model("at-powertrain", gear=gear))
        assert [m["frequency_hz"] for m in doc["modes"]] == pytest.approx(list(ref.frequencies_hz))
    with pytest.raises(SystemExit):  # argparse: gear outside 1..4
        modes_cmd.main(["--model", "at-powertrain", "--gear", "9"])


def test_calibration_tool_matches_and_rewrites_values_in_place(tmp_path: Path) -> None:
    import dataclasses

    from twin.fit.detailed import TABLE2_DETAILED, match_table2, write_params

    p = load_detailed_params()
    matches = match_table2(build_detailed(p))
    assert sorted(m.name for m in matches) == sorted(t[0] for t in TABLE2_DETAILED)
    assert len({m.model_index for m in matches}) == len(matches)
    assert all(abs(m.model_hz / m.table_hz - 1) <= 0.03 and m.mac >= 0.8 for m in matches)
    f = tmp_path / "p.toml"
    f.write_text(DEFAULT_DETAILED_PARAMS.read_text(encoding="utf-8"), encoding="utf-8")
    changed = dataclasses.replace(
        p, inertia_turbine_kgm2=0.123, stiffness_input_shaft_nm_per_rad=4.5e4
    )
    write_params(f, changed, ("inertia_turbine_kgm2", "stiffness_input_shaft_nm_per_rad"))
    q = load_detailed_params(f)
    assert q.inertia_turbine_kgm2 == 0.123 and q.stiffness_input_shaft_nm_per_rad == 4.5e4
    assert q.inertia_clutch_drum_kgm2 == p.inertia_clutch_drum_kgm2
    old = DEFAULT_DETAILED_PARAMS.read_text(encoding="utf-8").splitlines()
    new = f.read_text(encoding="utf-8").splitlines()
    assert [ln.split("#", 1)[-1] for ln in old] == [ln.split("#", 1)[-1] for ln in new]
