"""Packaging: pyproject's explicit package list covers every package of the tree, the package
data globs match the files the code loads (the DBC and the parameter files), and the wheel built
from the tree, installed in a fresh venv, runs ``rigtwin demo`` and ``rigtwin replay`` from
another directory (``pytest -m packaging``: ~40 s)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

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


# -- the wheel, installed into a fresh venv, run from outside the repository ---------------------
# One module-scoped install (~10 s: build, venv, install), then the README's two first commands.
# The fresh venv reaches the dev venv's dependencies through a .pth *path line*: a directory named
# there is added to sys.path but its own .pth files (the dev venv's editable-install finder) are
# not processed, so ``rigtwin`` itself can only come from the wheel.

BUILD_INPUTS = ("pyproject.toml", "README.md", "LICENSE",
                "daq", "dbc", "emulator", "rigtwin", "twin")


def _run(cmd: list[str], *, cwd: Path, env: dict[str, str] | None = None,
         timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def _build_wheel(src: Path, dist: Path) -> Path:
    """``pip wheel`` of the copied tree: without build isolation when this environment has the
    backend pyproject asks for, else isolated (setuptools from the configured index); skipped
    only when no backend can be had at all (offline, no setuptools>=77 here)."""
    from importlib.metadata import version as dist_version

    setuptools_major = int(dist_version("setuptools").split(".")[0])
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(dist), str(src)]
    if setuptools_major >= 77:
        cmd.insert(5, "--no-build-isolation")
    done = _run(cmd, cwd=src.parent)
    if done.returncode != 0 and "--no-build-isolation" not in cmd and (
            "satisfies the requirement setuptools" in done.stdout + done.stderr):
        pytest.skip("no setuptools>=77 here and none to fetch for an isolated build")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (wheel,) = dist.glob("rigtwin-*.whl")
    return wheel


def _clean_env(fresh: Path) -> dict[str, str]:
    """No PYTHONPATH, nothing of the dev venv on PATH; rerun's config (analytics off, set by
    conftest) passed on. HOME is kept: the emulator's plan cache there (the same bytes as the
    repo's, so test_demo's entry) saves ~17 s of CPU re-simulating the plant."""
    env = {"PATH": f"{fresh / 'bin'}:/usr/bin:/bin", "HOME": str(Path.home()),
           "LANG": "C.UTF-8", "MPLBACKEND": "Agg"}
    passed = ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME", "RERUN_ANALYTICS")
    env.update({k: os.environ[k] for k in passed if k in os.environ})
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy: an in-tree build would leave build/ and *.egg-info in the repo
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in BUILD_INPUTS:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    wheel = _build_wheel(src, tmp / "dist")

    fresh = tmp / "venv"
    made = _run([sys.executable, "-m", "venv", "--without-pip", str(fresh)], cwd=tmp)
    assert made.returncode == 0, made.stderr
    python = fresh / "bin" / "python"
    # installed before the .pth exists, so pip sees no rigtwin already there
    done = _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
                 "--no-index", str(wheel)], cwd=tmp)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    purelib = "import sysconfig; print(sysconfig.get_path('purelib'))"
    site_dir = Path(_run([str(python), "-c", purelib], cwd=tmp).stdout.strip())
    (site_dir / "_rigtwin_dev_deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    work = tmp / "elsewhere"
    work.mkdir()
    return {"venv": fresh, "site": site_dir, "work": work, "wheel": wheel}


def _package_files(site_dir: Path) -> set[Path]:
    """What the install put into site-packages, bytecode caches (also numba's) left aside."""
    return {p for p in site_dir.rglob("*") if p.is_file() and "__pycache__" not in p.parts}


@pytest.mark.packaging
@pytest.mark.slow
def test_wheel_holds_the_data_files_and_the_metadata(installed: dict[str, Path]) -> None:
    import zipfile

    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    assert {"daq/dbc/rig.dbc", "twin/model/params/rig.toml", "rigtwin/__main__.py"} <= names
    assert {f"{pkg}/py.typed" for pkg in PACKAGES} <= names
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(installed["wheel"]).read(meta).decode()
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert f"Version: {project['version']}" in text
    assert "License-Expression: MIT" in text
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)


@pytest.mark.packaging
@pytest.mark.slow
def test_installed_rigtwin_comes_from_the_wheel(installed: dict[str, Path]) -> None:
    fresh, work = installed["venv"], installed["work"]
    env = _clean_env(fresh)
    probe = ("import rigtwin, daq.schema, twin.model.paramfile as pf; "
             "print(rigtwin.__file__); print(daq.schema.DEFAULT_DBC); "
             "print(pf.DEFAULT_RIG_PARAMS); print(rigtwin.__version__)")
    done = _run([str(fresh / "bin" / "python"), "-c", probe], cwd=work, env=env)
    assert done.returncode == 0, done.stderr
    *files, ver = done.stdout.split()
    for f in files:
        assert Path(f).is_relative_to(installed["site"]), f
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert ver == project["version"]
    for cmd in ([str(fresh / "bin" / "rigtwin"), "--version"],
                [str(fresh / "bin" / "python"), "-m", "rigtwin", "--version"]):
        done = _run(cmd, cwd=work, env=env)
        assert (done.returncode, done.stdout.strip()) == (0, f"rigtwin {ver}"), done.stderr


@pytest.mark.packaging
@pytest.mark.slow
def test_installed_demo_and_replay_run_from_another_directory(installed: dict[str, Path]) -> None:
    fresh, work, site_dir = installed["venv"], installed["work"], installed["site"]
    env = _clean_env(fresh)
    rigtwin = str(fresh / "bin" / "rigtwin")
    before = _package_files(site_dir)

    demo = _run([rigtwin, "demo", "--pre", "0.5", "--post", "2.5"], cwd=work, env=env)
    assert demo.returncode == 0, demo.stdout[-2000:] + demo.stderr[-2000:]
    assert "Traceback" not in demo.stderr
    (rec,) = (work / "recordings").glob("demo-*.mcap")  # the documented default: ./recordings
    for suffix in (".rrd", ".report.png", ".summary.json"):
        assert rec.with_name(rec.stem + suffix).stat().st_size > 1000
    summary = json.loads(rec.with_name(rec.stem + ".summary.json").read_text())
    assert summary["setup"]["masses_kg"] == [20.0, 20.0]

    shipped = REPO / "recordings" / "mass-release-2.mcap"
    listing = sorted(shipped.parent.iterdir())
    replay = _run([rigtwin, "replay", str(shipped), "--out-dir", "out", "-q"], cwd=work, env=env)
    assert replay.returncode == 0, replay.stderr[-2000:]
    assert replay.stdout == ""  # -q
    summary = json.loads((work / "out" / "mass-release-2.summary.json").read_text())
    assert summary["test_id"] == "102" and summary["setup"]["masses_kg"] == [20.0, 20.0]
    assert sorted(shipped.parent.iterdir()) == listing  # nothing written beside the input
    assert _package_files(site_dir) == before  # and nothing into site-packages
