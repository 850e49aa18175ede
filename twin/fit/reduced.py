"""Fit the reduced AT powertrain to the paper's table 2 (reduced model) and table 3.

``python -m twin.fit.reduced`` prints targets against the shipped file; ``--write`` refits and
rewrites the fitted values in ``twin/model/params/at_powertrain.toml`` in place (comments stay).

Reading of table 2. The text marks the reduced model's column in bold, which the OCR lost; each
pair is printed detailed first, reduced second (the table is titled "detailed model versus reduced
order model" and rig-facts lists the pairs in that order), so the reduced targets are the second
values: 6.41, 32.1, 33.0, 137, 247, 476, 1195, 1709, 2114 Hz, with the second mode-shape columns.

Stage 1 fits the inertias (the vehicle term J_10 and the tyre inertia fixed) and all ten stiffness
elements, in log space within plausible bounds, to the nine frequencies (weight 10 on relative
error), the mode-shape entries (weight 0.3 per entry, sign-free; 0.05 for transmission III, see
below), the 7.6 % that the drag adds to the first mode (first-order modal estimate; it sets the
turbine's share of the shuffle modal inertia) and the reach of table 3: the damping ratios that the
best non-negative set of the eight Voigt dampers can give with these shapes (first-order modal
estimate, non-negative least squares, mesh dampers held). Without that last term the shapes of the
top modes can leave table 3 out of reach of any physical damper set (one such fit gave
transmission I 2.0 %, not 2.5 %, or needed mesh dampers of ~1 N s/m). A weak pull keeps the values
near the typical starting ones. Stage 2 fits the six shaft/tyre dampers to table 3's first column
(d_1 = 0); the two mesh dampers stay at typical lubricant values (about 1 % and 2 % of each mesh's
critical damping). The tests check both columns with the exact complex eigenvalues.

Start. The least-squares fit is local. From the typical values it lands in a basin where the two
highest modes (about 1.7 and 2.1 kHz) have the right frequencies but swapped characters (driving
gear at 1.7 kHz, pinion at 2.1 kHz). The shipped values come from a multi-start search (random
log-uniform starts within the bounds, best kept) followed by this fit; ``--write`` refines from the
file's current values, so it stays in that basin.

Transmission III (2114 Hz). Table 2's reduced shape has the driven gear in phase with the driving
gear (driving 1.00, driven a = 0.55, UJ b = -0.13). The driven gear's equation of motion, with
a < 1 / n_T (mesh compressed), then needs ``J_driven < k4 (a - b) / (a omega^2)``, about
7e-9 k4, i.e. 2.5e-4 kg m^2 for k4 = 3.5e4 N m/rad: far too light for the ring gear, output hub and
parking gear (0.01-0.03 kg m^2), and the other modes hold k4 near that value. So this mode's shape
counts only weakly in the fit; it comes out with the table's character (driving gear leading, the
energy in the transmission) but the driven gear slightly out of phase, as in the detailed
model's transmission III (1.00 / -0.50 / 0.13), which the paper says the reduced one matches in
magnitude but not in sign.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares, nnls

from twin.model.modal import modal_analysis
from twin.powertrain.reduced import (
    DEFAULT_AT_PARAMS,
    PowertrainParams,
    build_powertrain,
    load_powertrain_params,
)

# Reduced model's natural frequencies (Hz), table 2, elastic modes in frequency order.
TABLE2_REDUCED_HZ: tuple[float, ...] = (6.41, 32.1, 33.0, 137.0, 247.0, 476.0, 1195.0, 1709.0,
                                        2114.0)
TABLE2_DETAILED_HZ: tuple[float, ...] = (6.54, 32.3, 33.2, 142.0, 250.0, 532.0, 1404.0, 1759.0,
                                         2503.0)
TABLE2_MODE_NAMES: tuple[str, ...] = (
    "driveline shuffle", "axle left", "axle right", "transmission and driveline I",
    "transmission and driveline II", "transmission I", "propeller shaft I",
    "propeller shaft II", "transmission III",
)
# Reduced-model mode shapes of table 2 (rows: modes above; columns: the ten coordinates).
TABLE2_REDUCED_SHAPES: tuple[tuple[float, ...], ...] = (
    (1.00, 0.99, 0.97, 0.66, 0.63, 0.60, 0.18, 0.05, 0.04, -0.01),
    (-0.18, -0.08, -0.03, -0.01, 0.08, 0.18, 0.06, 0.25, 1.00, 0.00),
    (-0.12, -0.05, -0.02, 0.00, 0.06, 0.13, 0.04, 1.00, -0.26, 0.00),
    (-0.09, 0.76, 0.96, 0.70, 0.86, 1.00, 0.29, 0.00, 0.00, 0.00),
    (0.02, -0.57, -0.33, -0.16, 0.39, 1.00, 0.30, 0.00, 0.00, 0.00),
    (0.00, -0.48, 0.95, 1.00, 0.46, -0.30, -0.11, 0.00, 0.00, 0.00),
    (0.00, 0.00, -0.04, -0.04, 1.00, 0.02, -0.05, 0.00, 0.00, 0.00),
    (0.00, 0.00, -0.02, 0.00, -0.85, 1.00, -0.16, 0.00, 0.00, 0.00),
    (0.00, 0.00, 1.00, 0.55, -0.13, 0.06, 0.00, 0.00, 0.00, 0.00),
)
# Table 3: damping ratios without and with the 2 N m s/rad turbine drag.
TABLE3_DAMPING: tuple[float, ...] = (0.006, 0.051, 0.052, 0.038, 0.027, 0.025, 0.054, 0.018, 0.020)
TABLE3_DAMPING_DRAG: tuple[float, ...] = (0.082, 0.051, 0.052, 0.038, 0.027, 0.025, 0.054, 0.018,
                                          0.020)

STIFFNESS_KEYS: tuple[str, ...] = (
    "inertia_turbine_kgm2", "inertia_clutch_drum_kgm2", "inertia_trans_driving_kgm2",
    "inertia_trans_driven_kgm2", "inertia_universal_joint_kgm2", "inertia_fd_pinion_kgm2",
    "inertia_fd_ring_kgm2", "inertia_hub_right_kgm2", "inertia_hub_left_kgm2",
    "stiffness_input_shaft_nm_per_rad", "stiffness_forward_sun_shaft_nm_per_rad",
    "stiffness_trans_mesh_n_per_m", "stiffness_output_shaft_nm_per_rad",
    "stiffness_propshaft_nm_per_rad", "stiffness_fd_mesh_n_per_m",
    "stiffness_axle_right_nm_per_rad", "stiffness_tyre_right_nm_per_rad",
    "stiffness_axle_left_nm_per_rad", "stiffness_tyre_left_nm_per_rad",
)
DAMPING_KEYS: tuple[str, ...] = (
    "damping_input_shaft_nms_per_rad", "damping_forward_sun_shaft_nms_per_rad",
    "damping_trans_mesh_ns_per_m", "damping_output_shaft_nms_per_rad",
    "damping_propshaft_nms_per_rad", "damping_fd_mesh_ns_per_m", "damping_axle_nms_per_rad",
    "damping_tyre_nms_per_rad",
)
# The two mesh (lubricant) dampers are typical values, not fitted: table 3's lightly damped
# kilohertz modes would otherwise drive them to ~0 (see the module doc).
MESH_DAMPING_KEYS: tuple[str, ...] = ("damping_trans_mesh_ns_per_m", "damping_fd_mesh_ns_per_m")
FITTED_DAMPING_KEYS: tuple[str, ...] = tuple(k for k in DAMPING_KEYS if k not in MESH_DAMPING_KEYS)
_DRAG_GAIN = TABLE3_DAMPING_DRAG[0] - TABLE3_DAMPING[0]  # 7.6 % added by d_1 = 2 N m s/rad
_SPAN = 6.0  # each fitted value stays within start / SPAN .. start * SPAN
# Stage-1 weights of each mode's shape residual (transmission III weak, see the module doc).
_SHAPE_WEIGHTS = np.array([0.3] * 8 + [0.05])
_FREQ_WEIGHT = 10.0


def modal_figures(p: PowertrainParams, drag: float = 0.0) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """Elastic frequencies (9,), damping ratios (9,) and shapes (9, 10), both meshes closed."""
    modes = [m for m in modal_analysis(build_powertrain(p, turbine_drag_nms_per_rad=drag),
                                       (1, 1)).modes if not m.rigid]
    return (np.array([m.frequency_hz for m in modes]), np.array([m.damping_ratio for m in modes]),
            np.array([m.shape for m in modes]))


def drag_gain(p: PowertrainParams, f1_hz: float, shape1: np.ndarray) -> float:
    """First-order damping added to mode 1 by d_1: d_1 phi_1^2 / (2 w_1 phi^T J phi)."""
    j = np.diag(build_powertrain(p, turbine_drag_nms_per_rad=0.0).inertia_kgm2)
    m = float(shape1 @ (j * shape1))
    return p.damping_turbine_drag_nms_per_rad * shape1[0] ** 2 / (2 * np.pi * 2 * f1_hz * m)


def _shape_residual(model: np.ndarray, table: np.ndarray) -> np.ndarray:
    out = []
    for a, b in zip(model, table, strict=True):
        s = 1.0 if float(a @ b) >= 0 else -1.0
        out.append(s * a - b)
    return np.concatenate(out)


def _replaced(p: PowertrainParams, keys: Sequence[str], log_values: np.ndarray) -> PowertrainParams:
    changes: dict[str, Any] = {k: float(np.exp(v)) for k, v in zip(keys, log_values, strict=True)}
    return replace(p, **changes)


def damper_matrices(p: PowertrainParams) -> np.ndarray:
    """Damping matrix of each unit damper of ``DAMPING_KEYS``, shape (8, 10, 10).

    The matrices depend on the geometry only (radii), not on the fitted inertias or stiffnesses.
    """
    out = []
    for key in DAMPING_KEYS:
        unit: dict[str, Any] = {k: float(k == key) for k in DAMPING_KEYS}
        q = replace(p, **unit)
        out.append(build_powertrain(q, turbine_drag_nms_per_rad=0.0).damping_nms_per_rad)
    return np.array(out)


def damping_reach(p: PowertrainParams, c_unit: np.ndarray, f_hz: np.ndarray,
                  shapes: np.ndarray) -> np.ndarray:
    """Table-3 damping ratios reachable with non-negative dampers, first-order estimate, (9,).

    ``zeta_i = sum_g c_g phi_i^T C_g phi_i / (2 omega_i phi_i^T J phi_i)``; the mesh dampers keep
    the file's values, the six others (c_g >= 0) minimise the relative error to table 3
    (non-negative least squares).
    """
    j = np.diag(build_powertrain(p, turbine_drag_nms_per_rad=0.0).inertia_kgm2)
    m = np.einsum("ij,j,ij->i", shapes, j, shapes)
    a = np.einsum("ij,gjk,ik->ig", shapes, c_unit, shapes) / (4 * np.pi * f_hz * m)[:, None]
    target = np.array(TABLE3_DAMPING)
    mesh = [DAMPING_KEYS.index(k) for k in MESH_DAMPING_KEYS]
    free = [DAMPING_KEYS.index(k) for k in FITTED_DAMPING_KEYS]
    fixed = a[:, mesh] @ np.array([getattr(p, k) for k in MESH_DAMPING_KEYS])
    aw = a[:, free] / target[:, None]
    scale = np.maximum(aw.max(axis=0), 1e-300)
    c, _ = nnls(aw / scale, 1.0 - fixed / target)
    return np.asarray(a[:, free] @ (c / scale) + fixed)


def fit_stiffness(p0: PowertrainParams) -> PowertrainParams:
    start = np.log([getattr(p0, k) for k in STIFFNESS_KEYS])
    target = np.array(TABLE2_REDUCED_HZ)
    shapes = np.array(TABLE2_REDUCED_SHAPES)
    c_unit = damper_matrices(p0)

    def params(x: np.ndarray) -> PowertrainParams:
        return _replaced(p0, STIFFNESS_KEYS, x)

    def res(x: np.ndarray) -> np.ndarray:
        pp = params(x)
        f, _, sh = modal_figures(pp)
        shape_res = _shape_residual(sh, shapes).reshape(len(target), -1)
        reach = damping_reach(pp, c_unit, f, sh)
        return np.concatenate([_FREQ_WEIGHT * (f / target - 1.0),
                               (_SHAPE_WEIGHTS[:, None] * shape_res).ravel(),
                               reach / np.array(TABLE3_DAMPING) - 1.0,
                               [drag_gain(pp, f[0], sh[0]) / _DRAG_GAIN - 1.0],
                               0.01 * (x - start)])

    span = np.log(_SPAN)
    sol = least_squares(res, start, bounds=(start - span, start + span), x_scale=1.0)
    return params(sol.x)


def mac(a: np.ndarray, b: np.ndarray) -> float:
    """Modal assurance criterion of two shapes (n,): 1 for parallel, 0 for orthogonal."""
    return float((a @ b) ** 2 / ((a @ a) * (b @ b)))


def fit_damping(p0: PowertrainParams) -> PowertrainParams:
    start = np.log([max(getattr(p0, k), 1e-3) for k in FITTED_DAMPING_KEYS])
    target = np.array(TABLE3_DAMPING)

    def params(x: np.ndarray) -> PowertrainParams:
        return _replaced(p0, FITTED_DAMPING_KEYS, x)

    def res(x: np.ndarray) -> np.ndarray:
        _, z, _ = modal_figures(params(x))
        return np.concatenate([z / target - 1.0, 0.001 * (x - start)])

    sol = least_squares(res, start, bounds=(start - 12.0, start + 12.0))
    return params(sol.x)


def report(p: PowertrainParams) -> str:
    f, z0, sh = modal_figures(p, 0.0)
    _, z2, _ = modal_figures(p, p.damping_turbine_drag_nms_per_rad)
    dofs = build_powertrain(p).dof_names
    lines = [f"{'mode':30s} {'paper Hz':>8s} {'model Hz':>8s} {'err %':>6s}  "
             f"{'zeta %':>6s} {'model':>6s}  {'+drag':>6s} {'model':>6s}  {'MAC':>5s}  "
             f"{'leading (table / model)'}"]
    for k, name in enumerate(TABLE2_MODE_NAMES):
        table = np.array(TABLE2_REDUCED_SHAPES[k])
        lead_t = dofs[int(np.argmax(np.abs(table)))]
        lead_m = dofs[int(np.argmax(np.abs(sh[k])))]
        lines.append(
            f"{name:30s} {TABLE2_REDUCED_HZ[k]:8.1f} {f[k]:8.1f} "
            f"{100 * (f[k] / TABLE2_REDUCED_HZ[k] - 1):6.2f}  {100 * TABLE3_DAMPING[k]:6.2f} "
            f"{100 * z0[k]:6.2f}  {100 * TABLE3_DAMPING_DRAG[k]:6.2f} {100 * z2[k]:6.2f}  "
            f"{mac(sh[k], table):5.3f}  {lead_t} / {lead_m}"
        )
    return "\n".join(lines)


def write_values(p: PowertrainParams, keys: Sequence[str]) -> None:
    text = DEFAULT_AT_PARAMS.read_text(encoding="utf-8")
    for field_name in keys:
        key = field_name.split("_", 1)[1]
        value = getattr(p, field_name)

        def sub(m: re.Match[str], v: float = value) -> str:
            return f"{m.group(1)}{v:.6g}{m.group(2)}"

        text, n = re.subn(rf"^({re.escape(key)}\s*=\s*)[^#\n]*?(\s*#|$)", sub, text,
                          count=1, flags=re.M)
        if n != 1:
            raise SystemExit(f"{DEFAULT_AT_PARAMS}: key {key} not found")
    DEFAULT_AT_PARAMS.write_text(text, encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m twin.fit.reduced", description=__doc__)
    ap.add_argument("--write", action="store_true", help="refit and rewrite the parameter file")
    args = ap.parse_args(argv)
    p = load_powertrain_params()
    if args.write:
        p = fit_stiffness(p)
        p = fit_damping(p)
        write_values(p, STIFFNESS_KEYS + FITTED_DAMPING_KEYS)
        p = load_powertrain_params()
    print(report(p))
    return 0


if __name__ == "__main__":
    sys.exit(main())
