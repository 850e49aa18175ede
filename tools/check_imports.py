#!/usr/bin/env python3
"""Check the import direction of the project's packages (issue 9), with ``ast`` only.

Reports, for every module of twin/, daq/, emulator/ and rigtwin/:

* **upward** imports: a module importing a layer it may not (the table ``MAY_IMPORT`` below,
  the same rules as the packages' ``__init__`` docstrings), wherever the import sits;
* **function-level** imports (inside a ``def``), which either dodge a cycle or defer a heavy
  import for start-up time; the second kind is fine when its line says so (a comment with
  "lazy" or "start-up"/"startup" on the import line or the line above), the first is listed;
* **string** references to modules (``importlib.import_module("...")``, or any string equal to
  a project module's name, as in a lazy registry) are treated as imports at function level.

``TYPE_CHECKING`` blocks count as imports (mypy follows them). Exit 1 when an upward import is
found, 0 otherwise; ``--strict`` also fails on unmarked function-level imports. Run from the repo
root: ``python tools/check_imports.py [--strict]``.
"""

from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass
from pathlib import Path

PACKAGES = ("twin", "daq", "emulator", "rigtwin")

#: layer -> the layers it may import (besides itself). A module's layer is the longest prefix of
#: its dotted name found here. Errors roots (twin.errors, daq.errors) may be imported by anyone
#: inside their package and by the layers that may import the package.
MAY_IMPORT: dict[str, frozenset[str]] = {
    # the shared error root (RigtwinError, which DaqError and TwinError subclass): a leaf that
    # imports nothing, so every layer may import it and the CLI catches one class
    "rigtwin.errors": frozenset(),
    "twin": frozenset(),  # twin/__init__.py, twin/errors.py
    "twin.model": frozenset({"twin"}),
    "twin.powertrain": frozenset({"twin", "twin.model"}),
    "twin.solvers": frozenset({"twin", "twin.model"}),
    "twin.experiments": frozenset({"twin", "twin.model", "twin.powertrain", "twin.solvers"}),
    "twin.fit": frozenset({"twin", "twin.model", "twin.powertrain", "twin.solvers",
                           "twin.experiments"}),
    "twin.sweep": frozenset({"twin", "twin.model", "twin.powertrain", "twin.solvers",
                             "twin.experiments"}),
    "daq": frozenset(),
    # the emulator's plant is not the twin: only the test plan (twin.experiments.definitions)
    "emulator": frozenset({"daq", "twin", "twin.experiments"}),
    "twin.analysis": frozenset({"daq", "twin", "twin.model", "twin.powertrain", "twin.solvers",
                                "twin.experiments", "twin.fit"}),
    # identification: fits the twin (fit, sweep's file naming) to recordings (analysis)
    "twin.identify": frozenset({"daq", "twin", "twin.model", "twin.powertrain", "twin.solvers",
                                "twin.experiments", "twin.fit", "twin.analysis", "twin.sweep"}),
    "twin.live": frozenset({"daq", "twin", "twin.model", "twin.powertrain", "twin.solvers",
                            "twin.experiments", "twin.fit", "twin.analysis"}),
    "twin.views": frozenset({"daq", "twin", "twin.model", "twin.powertrain", "twin.solvers",
                             "twin.experiments", "twin.fit", "twin.analysis", "twin.live",
                             "twin.identify"}),
    "rigtwin": frozenset({"daq", "emulator", "twin", "twin.model", "twin.powertrain",
                          "twin.solvers", "twin.experiments", "twin.fit", "twin.analysis",
                          "twin.live", "twin.views", "twin.sweep", "twin.identify"}),
}

#: layers every layer may import (see "rigtwin.errors" above)
SHARED = frozenset({"rigtwin.errors"})

LAZY_MARKERS = ("lazy", "start-up", "startup")
#: layers whose function-level imports are deferred for start-up time by policy: each CLI
#: command imports its machinery when it runs, so `rigtwin --help` stays fast
LAZY_BY_POLICY = frozenset({"rigtwin"})


@dataclass(frozen=True)
class Import:
    source: str  # importing module, dotted
    path: Path
    line: int
    target: str  # imported module, dotted (the longest project module it names)
    in_function: bool
    marked_lazy: bool


def layer(module: str) -> str | None:
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if name in MAY_IMPORT:
            return name
    return None


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _targets(node: ast.AST, source: str) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom):
        if node.level:  # relative: resolve against the importing package
            base = source.split(".")[: -node.level] if node.level else []
            mod = ".".join([*base, *([node.module] if node.module else [])])
        else:
            mod = node.module or ""
        # `from pkg import module` names a module; `from mod import name` names mod
        return [f"{mod}.{a.name}" for a in node.names] + [mod]
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module" and node.args
            and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
        return [node.args[0].value]
    return []


def scan(path: Path, root: Path, known: set[str]) -> list[Import]:
    source = module_name(path, root)
    text = path.read_text()
    lines = text.splitlines()
    tree = ast.parse(text, str(path))
    found: list[Import] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            names = _targets(child, source)
            if (isinstance(child, ast.Constant) and isinstance(child.value, str)
                    and "." in child.value and child.value in known):
                names = [child.value]  # a module named in a string (a lazy registry entry)
            if names:
                # the most specific project module each statement names
                mods = {n for n in names if n in known}
                if isinstance(child, ast.ImportFrom) and len(mods) > 1:
                    mods.discard(child.module or "")
                is_call = isinstance(child, ast.Call | ast.Constant)
                here = lines[child.lineno - 1].lower()
                above = lines[child.lineno - 2].lower() if child.lineno > 1 else ""
                lazy = any(m in here or m in above for m in LAZY_MARKERS)
                for m in sorted(mods):
                    found.append(Import(source, path, child.lineno, m, inside or is_call, lazy))
            visit(child, inside)

    visit(tree, False)
    unique = {(i.line, i.target): i for i in found}  # import_module("x") names x twice
    return [unique[k] for k in sorted(unique)]


def project_modules(root: Path) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            out[module_name(p, root)] = p
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tools/check_imports.py", description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=Path.cwd())
    ap.add_argument("--strict", action="store_true",
                    help="also fail on function-level imports not marked as lazy")
    args = ap.parse_args(argv)
    root: Path = args.root.resolve()
    modules = project_modules(root)
    known = set(modules)
    upward: list[str] = []
    local: list[str] = []
    for name, path in sorted(modules.items()):
        src_layer = layer(name)
        for imp in scan(path, root, known):
            dst_layer = layer(imp.target)
            if src_layer is None or dst_layer is None:
                continue
            where = f"{path.relative_to(root)}:{imp.line}: {name} -> {imp.target}"
            same_package = dst_layer == src_layer
            allowed = (same_package or dst_layer in MAY_IMPORT[src_layer]
                       or dst_layer in SHARED)
            if not allowed:
                upward.append(f"{where} ({src_layer} may not import {dst_layer})"
                              + (" [function-level]" if imp.in_function else ""))
            elif imp.in_function and not imp.marked_lazy and src_layer not in LAZY_BY_POLICY:
                local.append(where)
    for title, rows in (("upward imports", upward),
                        ("function-level imports not marked lazy", local)):
        print(f"{title}: {len(rows)}")
        for r in rows:
            print(f"  {r}")
    failed = bool(upward) or (args.strict and bool(local))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
