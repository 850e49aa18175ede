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
from collections.abc import Callable, Sequence
from pathlib import Path

from daq.errors import OutputError
from daq.outputs import add_force_argument, check_output
from rigtwin.commands._common import run_reporting_errors
from twin.errors import ExperimentError
from twin.identify.params import dump_params
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml
from twin.model.structure import STRUCTURES, with_structure
from twin.powertrain.models import get_model


def _write_atomic(path: Path, text: str, force: bool, what: str,
                  check: Callable[[Path], object] | None = None) -> None:
    """Write via a temporary file in the same directory so a failure leaves no half file (and
    ``check`` of the temporary file, raising, leaves none at all); without ``force`` it is
    linked into place, which fails rather than replace a file that appeared meanwhile."""
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror}") from exc
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        if check is not None:
            check(Path(tmp))
        if force:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
    except FileExistsError:
        raise OutputError(f"{path}: {what} already exists (created meanwhile); --force "
                          "replaces it") from None
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror}") from exc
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
            "examples:\n"
            "  rigtwin model export --model rig --experiment mass-release-2 --json rig.json\n"
            "  rigtwin model params --with split-rollers,splines -o start.toml"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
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
    pa = sub.add_parser(
        "params",
        prog="rigtwin model params",
        help="write a start parameter file for identify: the shipped rig plus structure",
        description=(
            "Write the shipped rig parameter file with structure your rig has and the paper's "
            "does not, declared at typical values, as the start of 'rigtwin identify --params' "
            "(which fits what the tests inform). Pieces: "
            + "; ".join(STRUCTURES) + " (see twin/model/structure.py)."
        ),
        epilog=(
            "example: rigtwin model params --with split-rollers,splines,stiffening-tyre "
            "-o start.toml"
        ),
    )
    pa.add_argument("--with", dest="pieces", default="", metavar="PIECE,...",
                    help=f"structure pieces, comma-separated: {', '.join(STRUCTURES)} "
                    "(default: none, the shipped file's values)")
    pa.add_argument("--params", type=Path, default=None,
                    help="parameter file to add them to (default: the shipped rig.toml)")
    pa.add_argument("-o", "--output", dest="out", required=True, metavar="OUT.toml",
                    help="parameter file to write")
    add_force_argument(pa, "OUT.toml")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("model", lambda: _run(args))


def _run_params(args: argparse.Namespace) -> int:
    src = args.params or DEFAULT_RIG_PARAMS
    check_output(args.out, force=args.force, inputs=[src], what="-o output")
    pieces = [p.strip() for p in args.pieces.split(",") if p.strip()]
    doc = with_structure(read_toml(Path(src)), pieces)
    header = (f"# {src} with {', '.join(pieces) or 'no structure pieces'} at typical values "
              "(rigtwin model params): a start for rigtwin identify --params\n\n")
    # loaded as identify --params will load it before it is in place: fail here, not there
    _write_atomic(Path(args.out), dump_params(doc, header), args.force, "-o output",
                  check=lambda tmp: get_model("rig", tmp))
    print(f"wrote {args.out}")
    return 0


def _run(args: argparse.Namespace) -> int:
    if args.action == "params":
        return _run_params(args)
    if args.out != "-":
        inputs = [args.params] if args.params is not None else []
        # before building anything
        check_output(args.out, force=args.force, inputs=inputs, what="--json output")
    from twin.model.export import export_dict

    options = {"with_bar": False} if args.no_bar else {}
    system = get_model(args.model, args.params, **options)
    experiment = None
    if args.experiment:
        from twin.experiments.registry import build_experiment

        experiment = build_experiment(args.experiment, system, **_overrides(args.set))
    elif args.set:
        raise ExperimentError("--set needs --experiment")
    text = json.dumps(export_dict(system, experiment), indent=1) + "\n"
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    _write_atomic(Path(args.out), text, args.force, "--json output")
    return 0


if __name__ == "__main__":
    sys.exit(main())
