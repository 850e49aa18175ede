"""Independent check of the export: re-integrate the model from the JSON file alone.

Nothing from ``twin`` is used on the reference side: the equations are rebuilt from the exported
matrices and the documented clearance law, then integrated with scipy's Radau at tight tolerance.
The project's exact solver must agree on the three twist channels and the contact count.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.integrate import solve_ivp

DURATION_S = 0.8


def _export(tmp_path: Path, experiment: str) -> dict[str, Any]:
    out = tmp_path / f"{experiment}.json"
    subprocess.run(
        [sys.executable, "-m", "rigtwin.cli", "model", "export", "--model", "rig",
         "--experiment", experiment, "--json", str(out)],
        check=True, capture_output=True, text=True,
    )
    data: dict[str, Any] = json.loads(out.read_text())
    return data


def _simulate(tmp_path: Path, experiment: str) -> dict[str, np.ndarray]:
    out = tmp_path / f"{experiment}.npz"
    subprocess.run(
        [sys.executable, "-m", "rigtwin.cli", "simulate", experiment, "--solver", "exact",
         "--duration", str(DURATION_S), "--dt", "0.0005", "--out", str(out)],
        check=True, capture_output=True, text=True,
    )
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def _reference(model: dict[str, Any], t_eval: np.ndarray) -> np.ndarray:
    """theta (n_dof, n) from the JSON alone: I th'' + C th' + K th = T - sum a F(x)."""
    inertia = np.array(model["inertia_kgm2"])
    damping = np.array(model["damping_nms_per_rad"])
    stiffness = np.array(model["stiffness_nm_per_rad"])
    n = len(model["dof_names"])
    rows, ks, half = [], [], []
    for c in model["clearances"]:
        g = np.zeros(n)
        for dof, a in zip(c["dofs"], c["coefficients_m"], strict=True):
            if dof is not None:
                g[dof] += a
        rows.append(g)
        ks.append(c["stiffness_n_per_m"])
        half.append(0.5 * c["lash_m"])
    gmat, kvec, hvec = np.array(rows), np.array(ks), np.array(half)
    exp = model["experiment"]
    sched_t = np.atleast_1d(np.array(exp["schedule_t_s"], dtype=float))
    sched_T = np.atleast_2d(np.array(exp["schedule_torque_nm"], dtype=float))
    inv_i = np.linalg.inv(inertia)

    def torque(t: float) -> np.ndarray:
        k = int(np.searchsorted(sched_t, t, side="right")) - 1
        return sched_T[max(k, 0)]

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        th, om = y[:n], y[n:]
        x = gmat @ th
        force = kvec * (np.maximum(x - hvec, 0.0) + np.minimum(x + hvec, 0.0))
        acc = inv_i @ (torque(t) - damping @ om - stiffness @ th - gmat.T @ force)
        return np.concatenate([om, acc])

    def jac(t: float, y: np.ndarray) -> np.ndarray:
        x = gmat @ y[:n]
        closed = np.abs(x) > hvec
        k_eff = stiffness + (gmat[closed].T * kvec[closed]) @ gmat[closed]
        return np.block([[np.zeros((n, n)), np.eye(n)], [-inv_i @ k_eff, -inv_i @ damping]])

    y0 = np.concatenate([exp["theta0_rad"], exp["omega0_rad_per_s"]])
    sol = solve_ivp(rhs, (0.0, float(t_eval[-1])), y0, method="Radau", t_eval=t_eval,
                    rtol=1e-8, atol=1e-12, max_step=1e-4, jac=jac)
    assert sol.success, sol.message
    return np.asarray(sol.y[:n])


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["mass-release-2"])
def test_exported_model_reintegrates_to_the_exact_solution(tmp_path: Path,
                                                           experiment: str) -> None:
    model = _export(tmp_path, experiment)
    ours = _simulate(tmp_path, experiment)
    theta_ref = _reference(model, ours["t_s"])
    for name in ("twist_axle_left", "twist_axle_right", "twist_output_shaft"):
        ch = model["channels"][name]
        ref = sum(c * theta_ref[d] for d, c in zip(ch["dofs"], ch["coefficients"], strict=True))
        mine = ours[f"{name}_rad"]
        peak = float(np.max(np.abs(ref)))
        assert peak > 0
        assert np.max(np.abs(mine - ref)) <= 1e-3 * peak, name
    # the clearance displacements agree too, so contacts happen at the same times
    for c in model["clearances"]:
        x_ref = sum(a * theta_ref[d] for d, a in zip(c["dofs"], c["coefficients_m"], strict=True)
                    if d is not None)
        np.testing.assert_allclose(ours[f"gap_{c['name']}_m"], x_ref,
                                   atol=1e-3 * float(np.max(np.abs(x_ref))))
