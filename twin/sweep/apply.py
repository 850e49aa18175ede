"""How a sweep's parameter values become a model and an experiment: generic over names.

Three kinds of names, resolved in this order:

* named scales (:data:`SCALES`): ``lash_scale`` multiplies every clearance's lash,
  ``lash_scale.parking_pawl`` one clearance's; likewise ``contact_stiffness_scale``,
  ``damping_scale`` (the viscous matrix C) and ``stiffness_scale`` (the shafts' K). Applied to the
  assembled System, so they work on any model;
* dotted parameter-file keys (``clearance.parking_pawl_lash_m``, ``load.arm_length_m``): the
  model's own file (the one it was built from) with the values replaced, written to a private
  temporary file and loaded by the model's validating loader, so any key of any model (also keys
  added later, e.g. friction) is sweepable and checked like a hand-edited file;
* everything else is an experiment field handed to the experiment builder
  (``mass_left_kg``, ``mean_load_torque_nm``, ``hand_torque_nm``, ``duration_s``, ...; for the
  driving event ``at-clunk``: the options of :func:`twin.experiments.clunk.run`), with the aliases
  of :data:`ALIASES` (``mass_kg``: the same mass on both bars).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError
from twin.model.paramfile import read_toml
from twin.model.system import Clearance, System
from twin.powertrain.models import get_model
from twin.sweep.spec import SweepError

ScaleFn = Callable[[System, float, str | None], System]


def _clearances(system: System, target: str | None,
                change: Callable[[Clearance], Clearance]) -> System:
    if target is not None:
        system.clearance(target)  # ModelError naming the model and the clearance
    cl = tuple(change(c) if target in (None, c.name) else c for c in system.clearances)
    return dataclasses.replace(system, clearances=cl)


def _lash(system: System, s: float, target: str | None) -> System:
    return _clearances(system, target, lambda c: dataclasses.replace(c, lash_m=c.lash_m * s))


def _contact_stiffness(system: System, s: float, target: str | None) -> System:
    return _clearances(system, target, lambda c: dataclasses.replace(
        c, stiffness_n_per_m=c.stiffness_n_per_m * s))


def _matrix(field_name: str) -> ScaleFn:
    def scale(system: System, s: float, target: str | None) -> System:
        if target is not None:
            raise SweepError(f"{field_name} scale takes no target (got .{target})")
        m = np.asarray(getattr(system, field_name), dtype=float) * s
        changed: dict[str, Any] = {field_name: m}
        return dataclasses.replace(system, **changed)

    return scale


# Explicit registry of named scales: name -> apply(system, factor, target clearance or None).
SCALES: dict[str, ScaleFn] = {
    "lash_scale": _lash,
    "contact_stiffness_scale": _contact_stiffness,
    "damping_scale": _matrix("damping_nms_per_rad"),
    "stiffness_scale": _matrix("stiffness_nm_per_rad"),
}

# Experiment-field aliases: one swept name sets several fields to the same value.
ALIASES: dict[str, tuple[str, ...]] = {
    "mass_kg": ("mass_left_kg", "mass_right_kg"),
}


def kind_of(name: str) -> str:
    """'scale', 'file' or 'experiment'."""
    head = name.split(".", 1)[0]
    if head in SCALES:
        return "scale"
    if "." in name:
        return "file"
    return "experiment"


def split(values: dict[str, float]) -> tuple[dict[str, float], dict[str, float], dict[str, Any]]:
    """(scales, file keys, experiment overrides with the aliases expanded)."""
    scales, keys, exp = {}, {}, {}
    for name, v in values.items():
        kind = kind_of(name)
        if kind == "scale":
            if not (v > 0 and math.isfinite(v)):
                raise SweepError(f"{name} = {v}: a scale must be positive and finite")
            scales[name] = v
        elif kind == "file":
            keys[name] = v
        else:
            for field_name in ALIASES.get(name, (name,)):
                exp[field_name] = v
    return scales, keys, exp


def apply_scales(system: System, scales: dict[str, float]) -> System:
    for name, v in sorted(scales.items()):
        head, _, target = name.partition(".")
        system = SCALES[head](system, v, target or None)
    return system


class ModelSource:
    """Builds the model for a case's file keys: one per distinct set, kept for reuse.

    A context manager owning its temporary directory; ``close()`` is safe twice.
    """

    def __init__(self, model: str, params_path: str | None, keep: int = 64) -> None:
        self.model = model
        self.base = get_model(model, params_path=None if params_path is None else Path(params_path))
        self.params_path = params_path
        self._doc: dict[str, Any] | None = None
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._built: dict[tuple[tuple[str, float], ...], System] = {}
        self._keep = keep

    def __enter__(self) -> ModelSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def file_path(self) -> str:
        """The parameter file the base model was built from."""
        if not self.base.params_path:
            raise SweepError(f"model {self.model!r} does not say which parameter file it was "
                             "built from; its file keys cannot be swept")
        return self.base.params_path

    def system(self, keys: dict[str, float]) -> System:
        if not keys:
            return self.base
        sig = tuple(sorted(keys.items()))
        found = self._built.get(sig)
        if found is None:
            path = self.write_params(keys)
            try:
                found = get_model(self.model, params_path=path)
            except TwinError as exc:  # name the user's file, not the private copy
                text = str(exc).replace(str(path), f"{self.file_path()} with the swept values")
                raise SweepError(text) from exc
            if len(self._built) >= self._keep:
                self._built.pop(next(iter(self._built)))
            self._built[sig] = found
        return found

    def write_params(self, keys: dict[str, float]) -> Path:
        """A private copy of the model's parameter file with ``keys`` replaced."""
        if self._doc is None:
            self._doc = read_toml(Path(self.file_path()))
        doc = copy.deepcopy(self._doc)
        for dotted, v in keys.items():
            *path, key = dotted.split(".")
            table: Any = doc
            for part in path:
                table = table.get(part) if isinstance(table, dict) else None
            if not isinstance(table, dict) or key not in table:
                raise SweepError(f"{dotted}: not a key of the parameter file {self.file_path()}")
            table[key] = v
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="rigtwin-sweep-")
        fd, name = tempfile.mkstemp(suffix=".toml", dir=self._tmp.name)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(dump_toml(doc))
        return Path(name)


def dump_toml(doc: dict[str, Any]) -> str:
    """A TOML document of nested tables of numbers, strings and booleans (parameter files)."""
    lines: list[str] = []

    def scalar(v: object, where: str) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v) if math.isfinite(v) else ("nan" if v != v else
                                                     ("inf" if v > 0 else "-inf"))
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x, where) for x in v) + "]"
        raise TwinError(f"{where}: cannot write a {type(v).__name__} to a parameter file")

    def table(t: dict[str, Any], prefix: str) -> None:
        subs = []
        for k, v in t.items():
            if isinstance(v, dict):
                subs.append((k, v))
            else:
                lines.append(f"{k} = {scalar(v, prefix + k)}")
        for k, v in subs:
            lines.append(f"\n[{prefix}{k}]")
            table(v, f"{prefix}{k}.")

    table(doc, "")
    return "\n".join(lines) + "\n"
