"""``rigtwin model export``: the JSON alone is enough to rebuild the model.

The checks rebuild everything from the file with plain numpy, following only the convention the
issue documents (x = a_i theta_i + a_j theta_j, dead-zone force, torques -a F).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.linalg

from rigtwin.commands import model as model_cmd
from twin.model.export import export_dict
from twin.model.modal import modal_analysis
from twin.model.paramfile import FrictionSpec, RigOptions
from twin.model.rig import build_rig, load_rig_params
from twin.powertrain.models import get_model


def _export(tmp_path: Path, *extra: str) -> dict[str, Any]:
    out = tmp_path / "rig.json"  # reused by design: --force
    assert model_cmd.main(["export", "--model", "rig", *extra, "--json", str(out),
                           "--force"]) == 0
    doc: dict[str, Any] = json.loads(out.read_text())
    return doc


def _gap_vector(cl: dict[str, Any], n: int) -> np.ndarray:
    g = np.zeros(n)
    for d, a in zip(cl["dofs"], cl["coefficients_m"], strict=True):
        if d is not None:
            g[d] += a
    return g


def _contact_force(cl: dict[str, Any], x: float) -> float:
    k, half = cl["stiffness_n_per_m"], 0.5 * cl["lash_m"]
    if x > half:
        return float(k * (x - half))
    if x < -half:
        return float(k * (x + half))
    return 0.0


def test_layout(tmp_path: Path) -> None:
    doc = _export(tmp_path)
    n = len(doc["dof_names"])
    assert n == 10
    for key in ("inertia_kgm2", "damping_nms_per_rad", "stiffness_nm_per_rad"):
        assert np.shape(doc[key]) == (n, n)
    assert [c["name"] for c in doc["clearances"]] == ["parking_pawl", "final_drive"]
    for c in doc["clearances"]:
        assert {"name", "dofs", "coefficients_m", "stiffness_n_per_m", "lash_m"} <= set(c)
    assert doc["clearances"][0]["dofs"][1] is None
    assert set(doc["channels"]) == {"twist_axle_left", "twist_axle_right", "twist_output_shaft"}
    assert "experiment" not in doc


@pytest.mark.parametrize("state", [(1, 1), (0, 1), (1, 0), (0, 0), (-1, 1)])
def test_round_trip_eigenfrequencies(tmp_path: Path, state: tuple[int, int]) -> None:
    doc = _export(tmp_path)
    n = len(doc["dof_names"])
    m = np.array(doc["inertia_kgm2"])
    k = np.array(doc["stiffness_nm_per_rad"])
    for cl, s in zip(doc["clearances"], state, strict=True):
        if s:
            g = _gap_vector(cl, n)
            k = k + cl["stiffness_n_per_m"] * np.outer(g, g)
    w2 = np.clip(scipy.linalg.eigh(k, m, eigvals_only=True), 0.0, None)
    f_json = np.sqrt(w2) / (2 * np.pi)
    f_ref = modal_analysis(get_model("rig"), state).frequencies_hz
    np.testing.assert_allclose(f_json, f_ref, rtol=1e-9, atol=1e-4)


def test_no_bar_export_differs(tmp_path: Path) -> None:
    a = np.array(_export(tmp_path)["inertia_kgm2"])
    b = np.array(_export(tmp_path, "--no-bar")["inertia_kgm2"])
    assert (a - b)[5, 5] > 1.0 and (a - b)[7, 7] > 1.0


def test_channels_match_the_model(tmp_path: Path) -> None:
    doc = _export(tmp_path)
    system = get_model("rig")
    theta = np.random.default_rng(3).normal(size=len(doc["dof_names"]))
    for name, ch in doc["channels"].items():
        value = sum(c * theta[d] for d, c in zip(ch["dofs"], ch["coefficients"], strict=True))
        assert value == pytest.approx(float(system.channel(name).evaluate(theta)), rel=1e-14)


@pytest.mark.parametrize("experiment", ["mass-release-1", "mass-release-2"])
def test_experiment_initial_state_is_an_equilibrium(tmp_path: Path, experiment: str) -> None:
    """theta0 balances torque_before under the documented dead-zone convention, lashes closed."""
    doc = _export(tmp_path, "--experiment", experiment)
    ex = doc["experiment"]
    assert ex["name"] == experiment
    n = len(doc["dof_names"])
    k = np.array(doc["stiffness_nm_per_rad"])
    theta0 = np.array(ex["theta0_rad"])
    torque = np.array(ex["torque_before_nm"])
    assert np.shape(ex["torque_after_nm"]) == (n,) and np.shape(ex["omega0_rad_per_s"]) == (n,)
    assert not np.any(ex["omega0_rad_per_s"])
    resid = k @ theta0 - torque
    for cl in doc["clearances"]:
        g = _gap_vector(cl, n)
        x = float(g @ theta0)
        assert x > 0.5 * cl["lash_m"], cl["name"]  # the masses load side +1
        resid = resid + g * _contact_force(cl, x)
    assert np.abs(resid).max() <= 1e-8 * np.abs(torque).max()
    # the released load is the difference of the torque vectors, at the hubs only
    released = np.array(ex["torque_before_nm"]) - np.array(ex["torque_after_nm"])
    assert np.flatnonzero(released).tolist() == doc["meta"]["load_dofs"]


def test_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.json"
    assert model_cmd.main(["export", "--model", "nope", "--json", str(out)]) == 1
    assert capsys.readouterr().err.startswith("rigtwin model: error: unknown model")
    assert not out.exists()
    assert model_cmd.main(["export", "--experiment", "juggling", "--json", str(out)]) == 1
    assert "juggling" in capsys.readouterr().err and not out.exists()
    assert model_cmd.main(["export", "--json", str(tmp_path / "no" / "dir.json")]) == 1
    assert "directory" in (err := capsys.readouterr().err) and "does not exist" in err
    out.write_text("keep")
    assert model_cmd.main(["export", "--json", str(out)]) == 1
    assert "already exists" in capsys.readouterr().err and out.read_text() == "keep"


def test_experiment_overrides(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = _export(tmp_path, "--experiment", "mass-release-1")["experiment"]
    more = _export(tmp_path, "--experiment", "mass-release-1", "--set", "mass_left_kg=10")
    ex, meta = more["experiment"], more["meta"]
    left, right = meta["load_dofs"]
    extra = 5.0 * meta["g_m_per_s2"] * meta["arm_length_m"]  # 5 kg more on the left bar
    assert ex["torque_before_nm"][left] == pytest.approx(
        base["torque_before_nm"][left] + meta["load_torque_sign"] * extra
    )
    assert ex["torque_before_nm"][right] == pytest.approx(base["torque_before_nm"][right])
    out = tmp_path / "y.json"
    assert model_cmd.main(["export", "--set", "mass_left_kg=1", "--json", str(out)]) == 1
    assert (
        model_cmd.main(
            ["export", "--experiment", "rocking", "--set", "mass_left_kg", "--json", str(out)]
        )
        == 1
    )
    assert "NAME=NUMBER" in capsys.readouterr().err and not out.exists()


def test_frictions_exported_only_when_declared() -> None:
    p = load_rig_params()
    assert "frictions" not in export_dict(build_rig(p))
    fr = RigOptions(frictions=(FrictionSpec("rollers", "tyre_left", "flywheel", 2.0, 2.5),))
    doc = export_dict(build_rig(replace(p, options=fr)))
    assert doc["frictions"] == [{"name": "rollers", "dofs": [6, 9], "torque_nm": 2.0,
                                 "stiction_torque_nm": 2.5}]
    assert "stiction_torque_nm" in doc["friction_convention"]
