"""A model (and optionally an experiment) as a self-contained JSON document, SI units.

Meant for independent checking: anyone can re-integrate the model from the document alone with
their own ODE solver (``rigtwin model export`` writes it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.model.system import System

CONVENTION = (
    "I theta'' + C theta' + K theta = T - sum_c a_c F_c. For each clearance, "
    "x = a_i theta_i + a_j theta_j (metres; j null = ground, a_j = 0); "
    "F = k (x - lash/2) for x > lash/2 (side +1), k (x + lash/2) for x < -lash/2 (side -1), "
    "else 0; "
    "it enters as generalised torques -a_i F on dof i and -a_j F on dof j. "
    "contact_damping_ns_per_m c adds c x' to F while in contact, clipped so that F never changes "
    "sign (never pulls the flanks together). Side +1 is the flank loaded by the hanging masses. "
    "Channels are linear combinations sum(coefficients * theta[dofs]). The experiment's torque "
    "vectors are T before t = 0 and from t = 0+; schedule rows apply from schedule_t_s on."
)

FRICTION_CONVENTION = (
    "Each friction element acts on v = omega_i - omega_j (j null = ground): sliding, it adds "
    "-torque_nm * sign(v) to dof i and the opposite to dof j; at v = 0 it holds (v stays 0) while "
    "the torque needed stays within stiction_torque_nm, and slides against it beyond."
)


def _floats(a: Any) -> Any:
    return np.asarray(a, dtype=float).tolist()


def _meta(system: System) -> dict[str, Any]:
    """The load and provenance entries, in the order (and with the keys) the format has."""
    meta: dict[str, Any] = {}
    load = system.load
    if load is not None:
        meta.update(load_dofs=list(load.dofs), load_torque_sign=load.torque_sign,
                    arm_length_m=load.arm_length_m, mean_load_torque_nm=load.mean_load_torque_nm,
                    g_m_per_s2=load.g_m_per_s2)  # fmt: skip
    elif system.vehicle is not None:
        meta["g_m_per_s2"] = system.vehicle.g_m_per_s2
    meta["params_path"] = system.params_path
    if load is not None:
        meta["with_bar"] = load.with_bar
    return meta


def export_dict(system: System, experiment: Any | None = None) -> dict[str, Any]:
    """The JSON document for ``system`` (and a ``twin.experiments.registry.ExperimentSetup`` if
    given; duck-typed, since twin.model sits below twin.experiments)."""
    doc: dict[str, Any] = {
        "model": system.name,
        "convention": CONVENTION,
        "dof_names": list(system.dof_names),
        "inertia_kgm2": _floats(system.inertia_kgm2),
        "damping_nms_per_rad": _floats(system.damping_nms_per_rad),
        "stiffness_nm_per_rad": _floats(system.stiffness_nm_per_rad),
        "clearances": [
            {
                "name": c.name,
                "dofs": [c.dofs[0], c.dofs[1]],
                "coefficients_m": [float(c.coefficients_m[0]), float(c.coefficients_m[1])],
                "stiffness_n_per_m": float(c.stiffness_n_per_m),
                "lash_m": float(c.lash_m),
                "contact_damping_ns_per_m": float(c.contact_damping_ns_per_m),
            }
            for c in system.clearances
        ],
        "channels": {
            ch.name: {
                "dofs": list(ch.dofs),
                "coefficients": [float(x) for x in ch.coefficients],
                "unit": ch.unit,
            }
            for ch in system.channels
        },
        "meta": _meta(system),
    }
    if system.frictions:  # only then, so that viscous models export as before
        doc["friction_convention"] = FRICTION_CONVENTION
        doc["frictions"] = [
            {"name": f.name, "dofs": [f.dofs[0], f.dofs[1]], "torque_nm": float(f.torque_nm),
             "stiction_torque_nm": float(f.stiction_torque_nm)}
            for f in system.frictions
        ]
    if experiment is not None:
        doc["experiment"] = {
            "name": experiment.name,
            "torque_before_nm": _floats(experiment.torque_before_nm),
            "torque_after_nm": _floats(experiment.torque_after_nm),
            "theta0_rad": _floats(experiment.theta0_rad),
            "omega0_rad_per_s": _floats(experiment.omega0_rad_per_s),
        }
        for extra in ("state0", "duration_s", "schedule_t_s", "schedule_torque_nm"):
            if hasattr(experiment, extra):
                value = getattr(experiment, extra)
                doc["experiment"][extra] = (
                    list(value) if isinstance(value, tuple) else _floats(value)
                )
    return doc
