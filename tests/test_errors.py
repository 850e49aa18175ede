"""One error root: every exception class of the project derives from rigtwin.errors.RigtwinError,
rigtwin.errors imports nothing, and the CLI reports any RigtwinError as one line, exit 1."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from rigtwin.commands._common import run_reporting_errors
from rigtwin.errors import RigtwinError

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("twin", "daq", "emulator", "rigtwin")


def _exception_classes() -> list[tuple[str, str]]:
    """(module, class) of every class whose base's name ends in Error or Exception."""
    out = []
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ClassDef) and any(
                        (b.id if isinstance(b, ast.Name) else getattr(b, "attr", "")
                         ).endswith(("Error", "Exception")) for b in node.bases):
                    out.append((module, node.name))
    return out


def test_every_project_exception_is_a_rigtwin_error() -> None:
    found = _exception_classes()
    assert len(found) >= 15  # the daq and twin hierarchies at least
    strays = [f"{m}.{c}" for m, c in found
              if not issubclass(getattr(importlib.import_module(m), c), RigtwinError)]
    assert strays == []


def test_error_root_is_a_leaf() -> None:
    tree = ast.parse((REPO / "rigtwin" / "errors.py").read_text())
    assert [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)] == []


def test_cli_reports_any_rigtwin_error_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    class Odd(RigtwinError):  # neither a DaqError nor a TwinError
        pass

    def run() -> int:
        raise Odd("thing.toml: key x: bad")

    assert run_reporting_errors("demo", run) == 1
    assert capsys.readouterr().err == "rigtwin demo: error: thing.toml: key x: bad\n"
