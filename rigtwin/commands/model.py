"""``rigtwin model export``: write a model (and optionally an experiment) as self-contained JSON.

The file is meant for independent checking: anyone can re-integrate the model from it alone with
their own ODE solver. SI units throughout.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from daq.errors import DaqError
from daq.outputs import add_force_argument, check_output
from twin.errors import ExperimentError, TwinError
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


def _floats(a: Any) -> Any:
    return np.asarray(a, dtype=float).tolist()


def export_dict(system: System, experiment: Any | None = None) -> dict[str, Any]:
    """The JSON document for ``system`` (and an ``ExperimentSetup`` if given)."""
    meta_keys = ("load_dofs", "load_torque_sign", "arm_length_m", "mean_load_torque_nm",
                 "g_m_per_s2", "with_bar", "params_path")  # fmt: skip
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
        "meta": {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in system.meta.items()
            if k in meta_keys
        },
    }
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


def _write_atomic(path: Path, text: str, force: bool = False) -> None:
    """Write via a temporary file in the same directory so a failure leaves no half file;
    without ``force`` it is linked into place, which fails rather than replace a file that
    appeared meanwhile."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        if force:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def _overrides(items: Sequence[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise ExperimentError(f"bad override {item!r}: expected NAME=NUMBER") from None
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rigtwin model",
        description=(
            "Model utilities. 'export' writes the linear part (I, C, K without the clearance "
            "elements), every clearance element with its coefficients, stiffness and lash, the "
            "derived channels and, with --experiment, the torque vectors before and after release "
            "and the initial state, as JSON in SI units: enough to re-integrate the model with any "
            "ODE solver."
        ),
        epilog=(
            "example: rigtwin model export --model rig --experiment mass-release-2 --json rig.json"
        ),
    )
    sub = ap.add_subparsers(dest="action", required=True, metavar="ACTION")
    ex = sub.add_parser(
        "export",
        prog="rigtwin model export",
        help="write a model (and optionally an experiment) as JSON",
        description="Write a model (and optionally an experiment) as self-contained JSON.",
    )
    ex.add_argument("--model", default="rig", help="registered model name (default: rig)")
    ex.add_argument("--params", type=Path, default=None, help="parameter file (default: shipped)")
    ex.add_argument(
        "--no-bar", action="store_true", help="remove the torsion bar + electromagnet inertia"
    )
    ex.add_argument("--experiment", default=None, help="also export this registered experiment")
    ex.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="experiment override, repeatable (e.g. --set mass_left_kg=10 --set duration_s=2)",
    )
    ex.add_argument(
        "--json", dest="out", required=True, metavar="OUT", help="output file ('-' for stdout)"
    )
    add_force_argument(ex, "OUT")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.out != "-":
        inputs = [args.params] if args.params is not None else []
        try:  # before building anything
            check_output(args.out, force=args.force, inputs=inputs, what="--json output")
        except DaqError as exc:
            print(f"rigtwin model: error: {exc}", file=sys.stderr)
            return 1
    try:
        from twin.powertrain.models import get_model

        options = {"with_bar": False} if args.no_bar else {}
        system = get_model(args.model, args.params, **options)
        experiment = None
        if args.experiment:
            from twin.experiments.registry import build_experiment

            experiment = build_experiment(args.experiment, system, **_overrides(args.set))
        elif args.set:
            raise ExperimentError("--set needs --experiment")
        text = json.dumps(export_dict(system, experiment), indent=1) + "\n"
    except TwinError as exc:
        print(f"rigtwin model: error: {exc}", file=sys.stderr)
        return 1
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    try:
        _write_atomic(Path(args.out), text, args.force)
    except FileExistsError:
        print(f"rigtwin model: error: {args.out}: --json output already exists (created "
              "meanwhile); --force replaces it", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"rigtwin model: error: cannot write {args.out}: {exc.strerror}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
