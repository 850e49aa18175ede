"""Packaging: pyproject's explicit package list covers every package of the tree, and the package
data globs match the files the code loads (the DBC and the parameter files)."""

from __future__ import annotations

import tomllib
from pathlib import Path

from daq.schema import DEFAULT_DBC

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("twin", "daq", "rigtwin", "emulator")
SETUPTOOLS = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]


def _source_dir(package: str) -> Path:
    """Where setuptools takes ``package`` from: its package-dir entry, else its dotted path."""
    mapped = SETUPTOOLS.get("package-dir", {})
    parts = package.split(".")
    for n in range(len(parts), 0, -1):
        head = ".".join(parts[:n])
        if head in mapped:
            return REPO / mapped[head] / Path(*parts[n:])
    return REPO / Path(*parts)


def test_every_package_directory_is_listed() -> None:
    in_tree = {".".join(p.parent.relative_to(REPO).parts)
               for pkg in PACKAGES for p in (REPO / pkg).rglob("__init__.py")}
    listed = set(SETUPTOOLS["packages"])
    assert in_tree - listed == set()
    assert {"daq.dbc"} <= listed
    for package in listed:
        assert (_source_dir(package) / "__init__.py").is_file(), package


def test_package_data_globs_match_the_shipped_files() -> None:
    data = SETUPTOOLS["package-data"]
    matched: set[Path] = set()
    for package, globs in data.items():
        assert package in SETUPTOOLS["packages"]
        for pattern in globs:
            hits = sorted(_source_dir(package).glob(pattern))
            assert hits, f"{package}: {pattern} matches nothing"
            matched.update(h.resolve() for h in hits)
    shipped = [*(REPO / "dbc").glob("*.dbc"), *(REPO / "twin" / "model" / "params").glob("*")]
    assert {p.resolve() for p in shipped} - matched == set()
    assert DEFAULT_DBC.resolve() in matched  # what the code loads is what gets installed


def test_default_dbc_is_the_rig_database() -> None:
    assert DEFAULT_DBC.name == "rig.dbc" and DEFAULT_DBC.is_file()
    assert "BO_ " in DEFAULT_DBC.read_text()
