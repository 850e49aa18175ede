"""The model registry: every model the twin builds, by name (``get_model("rig")``).

It sits in twin.powertrain, the lowest layer that sees every model: the rig
(:mod:`twin.model.rig`) below it and the powertrain models beside it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from twin.errors import ModelError
from twin.model import rig
from twin.model.system import System


def _lazy(module: str) -> Callable[..., System]:
    """A factory that imports ``module`` on first use and calls its ``build(params_path, **opts)``.

    Lazy for start-up: the powertrain models live in their own modules; importing them only when
    asked keeps the registry cheap for the rig tools.
    """

    def factory(params_path: Path | None = None, **options: Any) -> System:
        built: System = importlib.import_module(module).build(params_path, **options)
        return built

    return factory


# Explicit registry, never discovered by scanning: name -> factory(params_path, **options).
MODELS: dict[str, Callable[..., System]] = {
    "rig": rig.build,
    # reduced 10-DOF AT powertrain, paper section 5 (lazy: start-up, see _lazy)
    "at-powertrain": _lazy("twin.powertrain.reduced"),
    # detailed 26-DOF AT powertrain, paper section 4 (lazy: start-up, see _lazy)
    "at-detailed": _lazy("twin.powertrain.detailed"),
}


def get_model(name: str, params_path: Path | None = None, **options: Any) -> System:
    """Build a registered model by name from a parameter file (default: the shipped one)."""
    try:
        factory = MODELS[name]
    except KeyError:
        raise ModelError(f"unknown model {name!r}; known: {', '.join(sorted(MODELS))}") from None
    return factory(params_path, **options)
