"""``rigtwin modes``: natural frequencies, damping ratios and mode shapes of a model."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from rigtwin.commands._common import run_reporting_errors
from twin.errors import ModelError
from twin.model.system import System

_ALIASES = {"pawl": "parking_pawl", "fd": "final_drive"}
_VALUES = {"+1": 1, "1": 1, "-1": -1, "0": 0, "open": 0, "closed": 1, "+": 1, "-": -1}


def parse_state(system: System, text: str | None) -> tuple[int, ...]:
    """Parse ``name=+1,name=0,...``; unnamed clearances stay closed on side +1."""
    names = [c.name for c in system.clearances]
    state = dict.fromkeys(names, 1)
    if not text:
        return tuple(state.values())
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key = _ALIASES.get(key.strip(), key.strip())
        if not sep or key not in state:
            raise ModelError(
                f"bad contact state {item!r}: expected NAME=+1|-1|0 with NAME one of "
                f"{', '.join(names)}"
            )
        if value.strip() not in _VALUES:
            raise ModelError(f"bad contact state {item!r}: value must be +1, -1 or 0 (open)")
        state[key] = _VALUES[value.strip()]
    return tuple(state.values())


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rigtwin modes",
        description=(
            "Modal analysis of a model in one contact state: undamped natural frequencies, damping "
            "ratios from the damped (state-space) eigenproblem and mode shapes normalised so the "
            "largest entry is +1 (the paper's table 2). Rigid-body modes are listed at 0 Hz."
        ),
        epilog=(
            "examples:\n"
            "  rigtwin modes --model rig\n"
            "  rigtwin modes --model rig --no-bar --json\n"
            "  rigtwin modes --model rig --state parking_pawl=0,final_drive=+1\n"
            "  rigtwin modes --model at-detailed --gear 2\n"
            "  rigtwin modes --model at-powertrain --gear 2 --json\n"
            "contact state: +1 / -1 closed on that flank (+1 is the flank the hanging masses\n"
            "load), 0 open; clearances not named stay at +1. Aliases: pawl, fd.\n"
            "--gear selects the forward gear of the AT powertrain models (paper table 1);\n"
            "at-detailed grounds the differential spiders unless --spiders-free."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--model",
        default="rig",
        help="registered model name: rig, at-powertrain or at-detailed (default: rig)",
    )
    ap.add_argument(
        "--gear",
        type=int,
        choices=(1, 2, 3, 4),
        default=None,
        help="AT powertrain models: forward gear 1..4 (default: the model's, 2nd)",
    )
    ap.add_argument(
        "--spiders-free",
        action="store_true",
        help="at-detailed: leave the differential free (default: spiders grounded)",
    )
    ap.add_argument("--params", type=Path, default=None, help="parameter file (default: shipped)")
    ap.add_argument(
        "--no-bar", action="store_true", help="remove the torsion bar + electromagnet inertia"
    )
    ap.add_argument(
        "--state", default=None, help="contact state, e.g. parking_pawl=+1,final_drive=0"
    )
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    return ap


def _table(result_json: dict[str, object], dof_names: Sequence[str]) -> str:
    modes = result_json["modes"]
    assert isinstance(modes, list)
    state = result_json["contact_state"]
    lines = [f"model {result_json['model']}, contact state {state}", ""]
    head = f"{'#':>2s} {'mode':20s} {'f (Hz)':>9s} {'zeta (%)':>8s}"
    width = max(7, *(len(n) for n in dof_names))
    lines.append(head)
    for k, m in enumerate(modes):
        lines.append(
            f"{k + 1:2d} {m['name']:20s} {m['frequency_hz']:9.3f} {100 * m['damping_ratio']:8.2f}"
        )
    lines += [
        "",
        "mode shapes (largest entry +1):",
        f"{'coordinate':{width}s} " + " ".join(f"{k + 1:>6d}" for k in range(len(modes))),
    ]
    for i, name in enumerate(dof_names):
        lines.append(f"{name:{width}s} " + " ".join(f"{m['shape'][i]:6.2f}" for m in modes))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("modes", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from twin.model.modal import modal_analysis
    from twin.powertrain.models import get_model

    options: dict[str, object] = {"with_bar": False} if args.no_bar else {}
    if args.gear is not None:
        options["gear"] = args.gear
    if args.spiders_free:
        options["spiders_grounded"] = False
    system = get_model(args.model, args.params, **options)
    state = parse_state(system, args.state)
    result = modal_analysis(system, state)
    out: dict[str, object] = {
        "model": args.model,
        "contact_state": dict(zip(result.clearance_names, result.contact_state, strict=True)),
        "modes": [
            {
                "name": m.name,
                "frequency_hz": m.frequency_hz,
                "damping_ratio": m.damping_ratio,
                "shape": list(m.shape),
            }
            for m in result.modes
        ],
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(_table(out, system.dof_names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
