"""Modal analysis: eigen-equation, orthogonality, normalisation, damping, names, CLI."""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np
import pytest
import scipy.linalg

from rigtwin.commands import modes as modes_cmd
from twin.errors import ModelError
from twin.model.elements import Assembler, Inertia, InertialDamper, ShaftSpring
from twin.model.modal import modal_analysis
from twin.model.system import System
from twin.powertrain.models import get_model

STATES = list(itertools.product((1, 0, -1), repeat=2))


@pytest.fixture(scope="module")
def rig() -> System:
    return get_model("rig")


@pytest.mark.parametrize("state", STATES)
def test_eigen_equation_and_orthogonality(rig: System, state: tuple[int, int]) -> None:
    r = modal_analysis(rig, state)
    m = rig.inertia_kgm2
    k = rig.contact_stiffness(state)
    phi = r.shapes
    w2 = (2 * np.pi * r.frequencies_hz) ** 2
    for c in range(phi.shape[1]):
        resid = k @ phi[:, c] - w2[c] * m @ phi[:, c]
        scale = np.linalg.norm(k, 2) * np.linalg.norm(phi[:, c])
        assert np.linalg.norm(resid) <= 1e-12 * scale
    # mass-normalised, the shapes diagonalise both matrices: Phi^T I Phi = 1, Phi^T K Phi = w^2
    phi_n = phi / np.sqrt(np.diag(phi.T @ m @ phi))
    np.testing.assert_allclose(phi_n.T @ m @ phi_n, np.eye(rig.n_dof), atol=1e-10)
    np.testing.assert_allclose(phi_n.T @ k @ phi_n, np.diag(w2), atol=1e-10 * w2.max())


@pytest.mark.parametrize("state", STATES)
def test_sorted_normalised_and_named_uniquely(rig: System, state: tuple[int, int]) -> None:
    r = modal_analysis(rig, state)
    f = r.frequencies_hz
    assert np.all(np.diff(f) >= 0)
    for mode in r.modes:
        s = np.array(mode.shape)
        assert np.max(np.abs(s)) == pytest.approx(1.0, abs=1e-12)
        assert s[np.argmax(np.abs(s))] == pytest.approx(1.0, abs=1e-12)
    names = [mode.name for mode in r.modes]
    assert len(set(names)) == len(names)
    assert r.contact_state == state


def test_proportional_damping_ratios(rig: System) -> None:
    """C = a I + b K gives zeta = a / (2 w) + b w / 2 for every elastic mode (closed form)."""
    a, b = 0.8, 2e-6
    k = rig.contact_stiffness((1, 1))
    system = System(
        "prop",
        rig.dof_names,
        rig.inertia_kgm2,
        a * rig.inertia_kgm2 + b * k,
        k,
        mode_groups=rig.mode_groups,
        mode_pairs=rig.mode_pairs,
    )
    for mode in modal_analysis(system, ()).modes:
        w = 2 * np.pi * mode.frequency_hz
        assert mode.damping_ratio == pytest.approx(a / (2 * w) + b * w / 2, rel=1e-7)


def test_names_come_from_the_shapes(rig: System) -> None:
    r = modal_analysis(rig)
    hub_l, hub_r, fly = rig.dof("hub_left"), rig.dof("hub_right"), rig.dof("flywheel")
    left, right, shuffle = r.mode("axle left"), r.mode("axle right"), r.mode("shuffle")
    assert left.shape[hub_l] == 1.0 and abs(left.shape[hub_r]) < 1.0
    assert right.shape[hub_r] == 1.0 and abs(right.shape[hub_l]) < 1.0
    j = np.diag(rig.inertia_kgm2)
    ke = j * np.array(shuffle.shape) ** 2
    assert ke[fly] > 0.5 * ke.sum()
    assert shuffle.frequency_hz == min(m.frequency_hz for m in r.modes)
    # swap the two hubs' stiffnesses: the names follow the physics, not the index
    k = rig.stiffness_nm_per_rad.copy()
    ring = rig.dof("fd_ring")
    kl, kr = -k[ring, hub_l], -k[ring, hub_r]
    for hub, new in ((hub_l, kr), (hub_r, kl)):
        old = -k[ring, hub]
        k[ring, hub] = k[hub, ring] = -new
        k[hub, hub] += new - old
        k[ring, ring] += new - old
    swapped = dataclasses.replace(rig, name="swap", stiffness_nm_per_rad=k)
    rs = modal_analysis(swapped)
    assert rs.mode("axle right").frequency_hz < rs.mode("axle left").frequency_hz


def test_rigid_modes_without_meta_groups() -> None:
    s = Assembler(("a", "b", "c")).add(
        Inertia(0, 1.0), Inertia(1, 1.0), Inertia(2, 1.0), ShaftSpring(0, 1, 1e3)
    )
    r = modal_analysis(s.build("free"))
    assert [m.name for m in r.modes[:2]] == ["rigid body I", "rigid body II"]
    assert r.modes[2].name in ("a", "b")


def test_bad_state(rig: System) -> None:
    with pytest.raises(ModelError, match="contact state"):
        modal_analysis(rig, (1,))
    with pytest.raises(ModelError, match="contact state"):
        modal_analysis(rig, (2, 1))


def test_cli_json(capsys: pytest.CaptureFixture[str], rig: System) -> None:
    assert (
        modes_cmd.main(["--model", "rig", "--state", "parking_pawl=0,final_drive=-1", "--json"])
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"model", "contact_state", "modes"}
    assert doc["model"] == "rig"
    assert doc["contact_state"] == {"parking_pawl": 0, "final_drive": -1}
    ref = modal_analysis(rig, (0, -1))
    assert [m["frequency_hz"] for m in doc["modes"]] == pytest.approx(list(ref.frequencies_hz))
    assert doc["modes"][0]["frequency_hz"] == 0.0
    for m in doc["modes"]:
        assert set(m) == {"name", "frequency_hz", "damping_ratio", "shape"}
        assert len(m["shape"]) == rig.n_dof


def test_cli_no_bar_and_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert modes_cmd.main(["--no-bar", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    axles = [m["frequency_hz"] for m in doc["modes"] if m["name"].startswith("axle")]
    assert len(axles) == 2 and all(31.0 < f < 34.0 for f in axles)
    assert modes_cmd.main(["--state", "pawl=open"]) == 0
    out = capsys.readouterr().out
    assert "rigid body" in out and "hub_left" in out


def test_cli_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert modes_cmd.main(["--state", "clutch=1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rigtwin modes: error:") and "clutch" in err
    assert modes_cmd.main(["--model", "tractor"]) == 1
    assert "unknown model" in capsys.readouterr().err


def test_pair_names_in_phase_and_anti_phase(rig: System) -> None:
    """With the pawl open the two hubs share the axle modes equally: named as a pair."""
    r = modal_analysis(rig, (0, 1))
    hub_l, hub_r = rig.dof("hub_left"), rig.dof("hub_right")
    inph, anti = r.mode("axles in phase"), r.mode("axles anti-phase")
    assert inph.shape[hub_l] * inph.shape[hub_r] > 0 > anti.shape[hub_l] * anti.shape[hub_r]
    # in phase the differential moves too and softens the mode
    assert inph.frequency_hz < anti.frequency_hz


def test_overdamped_mode_is_flagged() -> None:
    j, k = 1.0, 100.0
    s = Assembler(("a",)).add(Inertia(0, j), ShaftSpring(0, None, k), InertialDamper(0, 50.0))
    (mode,) = modal_analysis(s.build("overdamped")).modes  # c = 2.5 x critical
    assert (mode.damping_ratio, mode.damped_frequency_hz) == (1.0, 0.0)
    assert mode.frequency_hz == pytest.approx(np.sqrt(k / j) / (2 * np.pi))


@pytest.mark.parametrize(
    ("name", "dof", "dt_s", "rtol"),
    [("shuffle", "flywheel", 1e-3, 1e-3), ("axle left", "hub_left", 1e-4, 0.1),
     ("axle right", "hub_right", 1e-4, 0.1)],
)  # fmt: skip
def test_damping_matches_free_decay(
    rig: System, name: str, dof: str, dt_s: float, rtol: float
) -> None:
    """Independent check of the non-proportional damping: logarithmic decrement of a free decay
    (exact linear propagation) started from the undamped mode shape. The axle modes are close
    together and beat a little, hence the looser tolerance there."""
    n = rig.n_dof
    m, k, c = rig.inertia_kgm2, rig.contact_stiffness((1, 1)), rig.damping_nms_per_rad
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(m, k), -np.linalg.solve(m, c)]])
    step = scipy.linalg.expm(a * dt_s)
    mode = modal_analysis(rig).mode(name)
    x = np.concatenate([np.array(mode.shape), np.zeros(n)])
    d = rig.dof(dof)
    y = np.empty(round(4.5 / mode.frequency_hz / dt_s))
    for i in range(y.size):
        y[i] = x[d]
        x = step @ x
    extrema = np.flatnonzero(
        (np.abs(y[1:-1]) > np.abs(y[:-2])) & (np.abs(y[1:-1]) >= np.abs(y[2:]))
    )
    amp = np.abs(y[extrema + 1])[:5]
    delta = 2 * np.log(amp[:-1] / amp[1:])  # per full cycle from successive half cycles
    zeta = float(np.mean(delta / np.sqrt(4 * np.pi**2 + delta**2)))
    assert zeta == pytest.approx(mode.damping_ratio, rel=rtol)
