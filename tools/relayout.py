#!/usr/bin/env python3
"""Issue 9, the mechanical part: move every module into its concept's package, rewrite references.

Run from the repo root of a clean checkout (``python tools/relayout.py``; ``--check`` only
verifies the tree against the tables and prints the plan). Everything comes from the tables below:

* ``MODULES`` old -> new dotted module name (``git mv`` of the file, and every reference rewritten:
  ``import``/``from`` statements, dotted names in strings, docs and comments such as
  ``python -m twin.calibrate``, monkeypatch targets, and file paths such as ``twin/exact.py``);
* ``DATA_DIRS`` data folders moved whole (``twin/params/`` beside ``twin/params.py`` goes);
* ``TESTS`` old -> new test file (tests mirror the packages; ``Path(__file__).parents[N]`` in a
  moved test is shifted by its change of depth);
* ``PACKAGES`` the new packages, each created with an ``__init__.py`` holding its docstring;
* ``RULES`` the few content edits the move needs beyond names (each must match, or the run fails);
* ``tools/relayout-patches/*.patch`` hand patches on the moved tree, applied with
  ``git apply --3way`` (small code moves that break the cycles listed in docs/layout-plan.md).

It is deterministic and idempotent: a tree already in the target layout is left alone (exit 0); a
tree with a mapped file missing, or with a module or test that no table knows, stops the run
before anything changes (exit 1), so modules added since the tables were written are noticed.
Afterwards ``ruff check --select I --fix`` re-sorts the rewritten imports. No shim modules stay.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import io
import re
import subprocess
import sys
import textwrap
import tokenize
from collections.abc import Callable
from pathlib import Path

# -- the tables ---------------------------------------------------------------------------------

#: old module -> new module. Modules of twin/ and daq/ not listed must be in KEEP.
MODULES: dict[str, str] = {
    # model core: the System contract, elements, modal analysis, parameter files, the rig model
    "twin.system": "twin.model.system",
    "twin.elements": "twin.model.elements",
    "twin.modal": "twin.model.modal",
    "twin.params": "twin.model.paramfile",
    "twin.model": "twin.model.rig",
    # the paper's automatic-transmission models
    "twin.gearsets": "twin.powertrain.gearsets",
    "twin.constraints": "twin.powertrain.constraints",
    "twin.detailed": "twin.powertrain.detailed",
    "twin.detailed_params": "twin.powertrain.detailed_params",
    "twin.powertrain": "twin.powertrain.reduced",
    "twin.driving": "twin.powertrain.driving",
    # solvers: the solve API, result records, scipy references; the exact solver's parts
    "twin.solvers": "twin.solvers.integrate",
    "twin.exact": "twin.solvers.exact.solver",
    "twin.exact_kernel": "twin.solvers.exact.kernel",
    "twin.exact_numpy": "twin.solvers.exact.numpy_loop",
    "twin.exact_regime": "twin.solvers.exact.regime",
    # experiments: the registry (rig free vibration, driving events) and the driving clunk
    "twin.experiments": "twin.experiments.registry",
    "twin.clunk": "twin.experiments.clunk",
    # fits of model parameters to the paper (not "calibration": that word is for the gauges)
    "twin.calibrate": "twin.fit.rig",
    "twin.calibrate_detailed": "twin.fit.detailed",
    "twin.powertrain_fit": "twin.fit.reduced",
    # measured against simulated
    "twin.testrun": "twin.analysis.testrun",
    "twin.measured": "twin.analysis.measured",
    "twin.sensors": "twin.analysis.calibration",
    "twin.compare": "twin.analysis.metrics",
    "twin.replay": "twin.analysis.replay",
    # the twin in step with a test
    "twin.online": "twin.live.online",
    "twin.online_worker": "twin.live.worker",
    "twin.online_process": "twin.live.process",
    "twin.online_rocking": "twin.live.rocking",
    # outputs
    "twin.dashboard": "twin.views.dashboard",
    "twin.webviewer": "twin.views.webviewer",
    "twin.report": "twin.views.report.sheet",
    "twin.report_modes": "twin.views.report.modes",
    "twin.report_panels": "twin.views.report.panels",
    "twin.clunk_report": "twin.views.report.clunk",
    # the rig emulator leaves daq: a plant and a sensor chain on a bus
    "daq.emulator": "emulator.rig",
    "daq.plant": "emulator.plant",
    "daq.sensors": "emulator.sensors",
    "daq.faults": "emulator.faults",
    # "play" puts frames on a bus; "replay" runs the twin against a recording
    "daq.replay": "daq.play",
}

#: modules that stay where they are (anything else in twin/ or daq/ stops the run)
KEEP: frozenset[str] = frozenset({
    "twin", "twin.errors",
    "daq", "daq.errors", "daq.bus", "daq.codec", "daq.export", "daq.mcapcopy", "daq.mcapio",
    "daq.mcapwrite", "daq.recorder", "daq.recover", "daq.schema", "daq.trigger",
    "daq.outputs", "daq.recordloop", "daq.source",
})

#: data folders moved whole: old -> new (relative to the repo root)
DATA_DIRS: dict[str, str] = {"twin/params": "twin/model/params"}

#: test files: old -> new. Files of tests/twin and tests/daq not listed must be in KEEP_TESTS.
TESTS: dict[str, str] = {
    "tests/twin/_chromium.py": "tests/twin/views/_chromium.py",
    "tests/twin/_dashboard_data.py": "tests/twin/views/_dashboard_data.py",
    "tests/twin/test_calibration.py": "tests/twin/fit/test_rig.py",
    "tests/twin/test_clunk.py": "tests/twin/experiments/test_clunk.py",
    "tests/twin/test_compare.py": "tests/twin/analysis/test_metrics.py",
    "tests/twin/test_constraints.py": "tests/twin/powertrain/test_constraints.py",
    "tests/twin/test_dashboard.py": "tests/twin/views/test_dashboard.py",
    "tests/twin/test_dashboard_browser.py": "tests/twin/views/test_dashboard_browser.py",
    "tests/twin/test_detailed.py": "tests/twin/powertrain/test_detailed.py",
    "tests/twin/test_driving.py": "tests/twin/powertrain/test_driving.py",
    "tests/twin/test_elements.py": "tests/twin/model/test_elements.py",
    "tests/twin/test_exact_backends.py": "tests/twin/solvers/test_exact_backends.py",
    "tests/twin/test_experiments.py": "tests/twin/experiments/test_registry.py",
    "tests/twin/test_export.py": "tests/twin/model/test_export.py",
    "tests/twin/test_export_reintegrate.py": "tests/twin/model/test_export_reintegrate.py",
    "tests/twin/test_gearsets.py": "tests/twin/powertrain/test_gearsets.py",
    "tests/twin/test_measured.py": "tests/twin/analysis/test_measured.py",
    "tests/twin/test_modal.py": "tests/twin/model/test_modal.py",
    "tests/twin/test_model.py": "tests/twin/model/test_rig.py",
    "tests/twin/test_online.py": "tests/twin/live/test_online.py",
    "tests/twin/test_params.py": "tests/twin/model/test_paramfile.py",
    "tests/twin/test_powertrain.py": "tests/twin/powertrain/test_reduced.py",
    "tests/twin/test_replay_pipeline.py": "tests/twin/analysis/test_replay.py",
    "tests/twin/test_report.py": "tests/twin/views/test_report.py",
    "tests/twin/test_sensors.py": "tests/twin/analysis/test_calibration.py",
    "tests/twin/test_solvers.py": "tests/twin/solvers/test_integrate.py",
    # CLI tests sit with the other CLI tests at the top of tests/
    "tests/twin/test_simulate_cli.py": "tests/test_simulate_cli.py",
    "tests/twin/test_simulate_clunk_cli.py": "tests/test_simulate_clunk_cli.py",
    "tests/daq/test_emulator.py": "tests/emulator/test_rig.py",
    "tests/daq/test_plant.py": "tests/emulator/test_plant.py",
    "tests/daq/test_replay.py": "tests/daq/test_play.py",
}

KEEP_TESTS: frozenset[str] = frozenset({
    "tests/twin/__init__.py", "tests/twin/_roundoff.py",
    "tests/daq/test_counters.py", "tests/daq/test_outputs.py", "tests/daq/test_readers.py",
    "tests/daq/__init__.py", "tests/daq/conftest.py", "tests/daq/feed_and_record.py",
    "tests/daq/test_bus.py", "tests/daq/test_codec.py", "tests/daq/test_end_to_end.py",
    "tests/daq/test_export.py", "tests/daq/test_info.py", "tests/daq/test_mcapcopy.py",
    "tests/daq/test_recorder.py", "tests/daq/test_recover.py", "tests/daq/test_trigger.py",
})

#: new package -> the docstring of its __init__.py (what lives there, what it may import;
#: tools/check_imports.py enforces the "may import" part)
PACKAGES: dict[str, str] = {
    "twin.model": "The model core: the System contract, torsional elements, modal analysis, "
                  "parameter files and their validator, the rig model and the model registry "
                  "(data: params/*.toml).\n\nMay import: twin.errors only.",
    "twin.powertrain": "The paper's automatic-transmission models: gear sets, clutch and brake "
                       "constraints, the detailed and reduced powertrains, the driving event's "
                       "inputs.\n\nMay import: twin.model.",
    "twin.solvers": "Time integration of a System: the solve API and its result records, scipy "
                    "references, and the exact piecewise-linear solver (exact/).\n\n"
                    "May import: twin.model.",
    "twin.solvers.exact": "The exact solver: per-regime linear algebra (regime), the compiled "
                          "event loop (kernel, numba), its numpy twin (numpy_loop) and the "
                          "solver that drives them (solver).\n\nMay import: twin.model.",
    "twin.experiments": "Experiments by name: the rig's free-vibration tests and the driving "
                        "events, as inputs for the solvers.\n\nMay import: twin.solvers, "
                        "twin.powertrain, twin.model.",
    "twin.fit": "Fits of model parameters to the paper's modal results (rig, detailed and "
                "reduced powertrain); run as scripts with --write.\n\nMay import: "
                "twin.experiments, twin.solvers, twin.powertrain, twin.model.",
    "twin.analysis": "Measured against simulated: a recording as arrays, the gauge calibration, "
                     "the metrics, running a recording against the twin (replay) and the "
                     "TestRun record the views draw.\n\nMay import: daq (reading recordings), "
                     "twin.fit, twin.experiments, twin.solvers, twin.powertrain, twin.model.",
    "twin.live": "The twin in step with a running test: the online twin, its worker thread and "
                 "child process, the start of a rocking test.\n\nMay import: twin.analysis, daq "
                 "(decoded samples, the trigger), and every layer below twin.analysis.",
    "twin.views": "Outputs for people: the Rerun dashboard and web viewer, PNG reports "
                  "(report/).\n\nMay import: twin.live, twin.analysis and every layer below; "
                  "Rerun is imported here only.",
    "twin.views.report": "PNG reports (matplotlib, Agg): one sheet per test (sheet, with its "
                         "panels and modes) and the driving clunk report (clunk).\n\n"
                         "May import: as twin.views.",
    "emulator": "The rig emulator: a perturbed plant (the twin's rig model with hidden "
                "parameters), the sensor chain and fault injection, put on any python-can bus "
                "in real time.\n\nMay import: daq, twin.experiments, twin.solvers, "
                "twin.powertrain, twin.model; nothing imports emulator but the CLI and tests.",
}

#: test packages created empty (an __init__.py with a one-line docstring)
TEST_PACKAGES: tuple[str, ...] = (
    "tests/emulator", "tests/twin/analysis", "tests/twin/experiments", "tests/twin/fit",
    "tests/twin/live", "tests/twin/model", "tests/twin/powertrain", "tests/twin/solvers",
    "tests/twin/views",
)

#: (file after the move, pattern, replacement): content edits beyond names; each must match
RULES: tuple[tuple[str, str, str], ...] = (
    # the emulator's plan cache hashes the rig model's source; model.py is now rig.py
    ("emulator/rig.py", r'twin_dir / "model\.py"', 'twin_dir / "rig.py"'),
    # the preloads of the VM driver: the emulator is its own top-level name now
    ("tests/vm/vm_driver.py", r"^(import (?:daq\.recorder|emulator\.rig)  # noqa: E402)$",
     r"\1, F401"),
    # (pyflakes reports one of the `import daq.x` lines that bind `daq`: now daq.recorder)
    ("tests/vm/vm_driver.py", r"^import daq\.play  # noqa: E402, F401$",
     "import daq.play  # noqa: E402"),
    ("daq/__init__.py", r"triggered MCAP recording, replay, emulation\.",
     "triggered MCAP recording, play\n(frames back on a bus). The emulator is the top-level "
     "``emulator`` package.\n\nImports nothing of twin, emulator or rigtwin."),
    ("twin/__init__.py", r"torsional lumped models of the rig with clearances, solvers, "
                         r"modal analysis\.",
     "torsional lumped models of the rig with clearances, solvers,\nexperiments, the "
     "measured-vs-simulated loop, the live twin and its views.\n\nLayers, each importing only "
     "those below it: views -> analysis/live -> fit -> experiments ->\nsolvers, powertrain -> "
     "model (see docs/layout-plan.md; tools/check_imports.py checks it)."),
    ("pyproject.toml", r'include = \["twin\*", "daq\*", "rigtwin\*"\]',
     'include = ["twin*", "daq*", "emulator*", "rigtwin*"]'),
    ("pyproject.toml", r'^twin = \["params/\*\.toml"\]', 'twin = ["model/params/*.toml"]'),
    ("pyproject.toml", r'files = \["twin", "daq", "rigtwin"\]',
     'files = ["twin", "daq", "emulator", "rigtwin"]'),
)

PATCH_DIR = Path("tools/relayout-patches")

#: files never rewritten: this script's tables and the plan must keep the old names
NO_REWRITE: frozenset[str] = frozenset({
    "tools/relayout.py", "tools/check_imports.py", "docs/layout-plan.md",
})
TEXT_SUFFIXES = frozenset({".py", ".md", ".toml", ".txt", ".cfg", ".ini", ".yml", ".yaml",
                           ".dbc", ".sh", ""})


class RelayoutError(Exception):
    """The tree does not match the tables: nothing was changed."""


# -- paths and names ----------------------------------------------------------------------------

def module_path(name: str) -> Path:
    """``twin.model.rig`` -> twin/model/rig.py (every name in MODULES is a plain module)."""
    return Path(*name.split(".")).with_suffix(".py")


def init_path(package: str) -> Path:
    """``twin.model`` -> twin/model/__init__.py."""
    return Path(*package.split("."), "__init__.py")


def tree_modules(root: Path, package: str) -> set[str]:
    """Dotted names of the modules git tracks under one top-level package."""
    out = git(root, "ls-files", "--", f"{package}/*.py").split()
    names = set()
    for f in out:
        p = Path(f)
        parts = p.with_suffix("").parts
        names.add(".".join(parts[:-1]) if parts[-1] == "__init__" else ".".join(parts))
    return names


def git(root: Path, *args: str) -> str:
    r = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise RelayoutError(f"git {' '.join(args)}: {r.stderr.strip()}")
    return r.stdout


# -- the state of the tree ----------------------------------------------------------------------

def state(root: Path) -> str:
    """'old' (ready to move), 'new' (already moved); raises on a tree that is neither."""
    old_mods = [m for m in MODULES if (root / module_path(m)).is_file()]
    new_mods = [m for m in MODULES.values() if (root / module_path(m)).is_file()]
    moved = [o for o, n in MODULES.items()
             if (root / module_path(n)).is_file() and not (root / module_path(o)).is_file()]
    if len(moved) == len(MODULES) and all((root / d).is_dir() for d in DATA_DIRS.values()):
        return "new"
    problems: list[str] = []
    if moved or new_mods:
        problems.append("partly moved already: " + ", ".join(sorted(moved or new_mods)))
    missing = [f"{m} ({module_path(m)})" for m in MODULES if m not in old_mods]
    if missing:
        problems.append("mapped modules missing: " + ", ".join(missing))
    for old in DATA_DIRS:
        if not (root / old).is_dir():
            problems.append(f"data folder {old}/ missing")
    for pkg in ("twin", "daq"):
        unknown = sorted(tree_modules(root, pkg) - set(MODULES) - KEEP)
        if unknown:
            problems.append(f"modules in {pkg}/ that no table knows (add them to MODULES or "
                            f"KEEP in tools/relayout.py): " + ", ".join(unknown))
    missing_t = [t for t in TESTS if not (root / t).is_file()]
    if missing_t:
        problems.append("mapped test files missing: " + ", ".join(missing_t))
    tracked = set(git(root, "ls-files", "--", "tests/twin/*.py", "tests/daq/*.py").split())
    unknown_t = sorted(f for f in tracked
                       if Path(f).parent.as_posix() in {"tests/twin", "tests/daq"}
                       and f not in TESTS and f not in KEEP_TESTS)
    if unknown_t:
        problems.append("test files that no table knows (add them to TESTS or KEEP_TESTS): "
                        + ", ".join(unknown_t))
    for pkg in sorted(PACKAGES):
        if (root / init_path(pkg)).exists():
            problems.append(f"target {init_path(pkg)} exists already")
    if problems:
        raise RelayoutError("\n  ".join(["the tree does not match the tables:", *problems]))
    return "old"


# -- rewriting references -----------------------------------------------------------------------

def _alternation(names: list[str]) -> str:
    return "|".join(re.escape(n) for n in sorted(names, key=len, reverse=True))


def build_rewriter() -> Callable[[str], str]:
    """One pass over a text: every old dotted name and file path becomes the new one."""
    test_mods = {o[:-3].replace("/", "."): n[:-3].replace("/", ".") for o, n in TESTS.items()}
    dotted = {**MODULES, **test_mods}
    paths = {module_path(o).as_posix(): module_path(n).as_posix() for o, n in MODULES.items()}
    paths.update(TESTS)
    dirs = {f"{o}/": f"{n}/" for o, n in DATA_DIRS.items()}
    # a name is not part of a longer name: nothing word-like or a dot before, no word after
    # (so rigtwin.x, self.twin.x and twin.exact_kernel vs twin.exact stay apart)
    dotted_re = re.compile(rf"(?<![\w.])({_alternation(list(dotted))})(?!\w)")
    path_re = re.compile(rf"(?<![\w./-])({_alternation(list(paths))})(?!\w)")
    dir_re = re.compile(rf"(?<![\w./-])({_alternation(list(dirs))})")
    # `from twin import a, b as c` (one line, or parenthesised over several)
    from_re = re.compile(
        r"^(?P<ind>[ \t]*)from[ \t]+(?P<pkg>twin|daq|tests\.twin|tests\.daq)[ \t]+import[ \t]+"
        r"(?P<names>\([^)]*\)|[^\n#]*?)(?P<tail>[ \t]*#[^\n]*)?$", re.M)

    def from_import(m: re.Match[str]) -> str:
        pkg, ind, tail = m["pkg"], m["ind"], m["tail"] or ""
        raw = m["names"].strip().strip("()")
        kept: list[str] = []
        moved: list[str] = []
        for item in (s.strip() for s in raw.replace("\n", " ").split(",")):
            if not item:
                continue
            name, _, alias = (p.strip() for p in item.partition(" as "))
            new = dotted.get(f"{pkg}.{name}")
            if new is None:
                kept.append(item)
                continue
            parent, leaf = new.rsplit(".", 1)
            bound = alias or name  # keep the name the code uses
            moved.append(f"from {parent} import {leaf}" + (f" as {bound}" if bound != leaf else ""))
        if not moved:
            return m.group(0)
        lines = ([f"from {pkg} import {', '.join(kept)}"] if kept else []) + moved
        return "\n".join(ind + s + (tail if i == 0 else "") for i, s in enumerate(lines))

    def rewrite(text: str) -> str:
        # each pass leaves text the later ones cannot match: paths have slashes, the dotted
        # pass never sees `from twin import x` (no dotted name in it), whose output has new names
        text = dir_re.sub(lambda m: dirs[m.group(1)], text)
        text = path_re.sub(lambda m: paths[m.group(1)], text)
        text = dotted_re.sub(lambda m: dotted[m.group(1)], text)
        return from_re.sub(from_import, text)

    return rewrite


_PARENTS_RE = re.compile(r"(Path\(__file__\)(?:\.resolve\(\))?\.parents)\[(\d+)\]")
_PARAMS_RE = re.compile(r'Path\(__file__\)(?:\.resolve\(\))?\.parent / "params"')


def fix_depth(text: str, old: str, new: str) -> str:
    """A moved file's ``Path(__file__).parents[N]`` keeps pointing at the same folder."""
    delta = len(Path(new).parts) - len(Path(old).parts)
    if delta == 0:
        return text
    return _PARENTS_RE.sub(lambda m: f"{m.group(1)}[{int(m.group(2)) + delta}]", text)


def fix_params_dir(text: str, new: str) -> str:
    """``Path(__file__).parent / "params"`` from a module that left twin/: the folder's new home."""
    here = Path(new).parent
    target = Path(DATA_DIRS["twin/params"])
    if here == target.parent:
        return text
    up = len(here.parts) - 1  # parents[up] is twin/
    rest = " / ".join(f'"{p}"' for p in target.parts[1:])
    return _PARAMS_RE.sub(f"Path(__file__).resolve().parents[{up}] / {rest}", text)


# -- lines the longer names pushed past the limit ----------------------------------------------

LINE_MAX = 100  # pyproject.toml [tool.ruff] line-length
_STRUCTURAL = re.compile(r'^(\*\s|-\s|:|\.\.|>>>|\d+\.|[-=]{3,}$|"""|\'\'\'|$)')
_ASSIGN_RE = re.compile(r"^(?P<name>[A-Z_][A-Za-z0-9_]*(?:: [^=]+)?) = (?P<expr>.+)$")
_STR_LINE_RE = re.compile(r'^(?P<ind>\s*)(?P<q>")(?P<body>[^"\\]*)"(?P<tail>[),\]]*)$')


def _docstring_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if not isinstance(body, list) or not body:
            continue
        first = body[0]
        if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                and isinstance(first.value.value, str) and first.end_lineno is not None):
            lines.update(range(first.lineno, first.end_lineno + 1))
    return lines


def _split_at(text: str, limit: int) -> tuple[str, str] | None:
    cut = text.rfind(" ", 0, limit + 1)
    while cut > 0 and text[cut - 1] == " ":
        cut -= 1
    if cut <= len(text) - len(text.lstrip()) + 1:
        return None
    return text[:cut], text[cut:].lstrip()


def reflow(text: str, original: str) -> str:
    """Re-wrap the prose and comments (and a few code shapes) that now run past LINE_MAX.

    Prose lines (docstrings, comment-only lines) spill their last words into the next line of
    the same paragraph, or onto a new line; a trailing comment moves above its code; a long
    ``NAME = expr`` gets parentheses; a lone string literal in brackets is split in two. Lines
    the original had already (ruff lets a pragma comment run long) are left alone.
    """
    lines = text.split("\n")
    before = set(original.split("\n"))
    if all(len(ln) <= LINE_MAX for ln in lines):
        return text
    try:
        doc = _docstring_lines(ast.parse(text))
    except SyntaxError:
        return text
    comment_at: dict[int, int] = {}  # line -> column of a trailing comment
    with contextlib.suppress(tokenize.TokenError):
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.COMMENT and tok.line[:tok.start[1]].strip():
                comment_at[tok.start[0]] = tok.start[1]
    out: list[str] = []
    i = 0
    while i < len(lines):
        ln, no = lines[i], i + 1
        if len(ln) <= LINE_MAX or ln in before or re.search(r"#\s*(noqa|type:|pragma)", ln):
            out.append(ln)
            i += 1
            continue
        ind = ln[: len(ln) - len(ln.lstrip())]
        stripped = ln.strip()
        is_doc = no in doc
        if is_doc or stripped.startswith("#"):
            prefix = ind + "# " if stripped.startswith("#") else ind
            body = stripped[2:] if stripped.startswith("# ") else stripped
            cont = prefix + ("  " if re.match(r"^[*-] ", body) else "")
            parts = _split_at(ln, LINE_MAX)
            if parts is None:
                out.append(ln)
                i += 1
                continue
            head, tail = parts
            out.append(head)
            nxt = lines[i + 1] if i + 1 < len(lines) else ""
            rest = nxt[len(cont):]
            same = (nxt.startswith(cont) and rest.strip() != "" and not rest.startswith(" ")
                    and not _STRUCTURAL.match(rest.strip()) and (no + 1 in doc) == is_doc
                    and (is_doc or nxt.lstrip().startswith("#")))
            if same:
                lines[i + 1] = cont + tail + ("" if tail.endswith("-") else " ") + rest
                i += 1
            else:
                lines[i] = cont + tail  # a new line, examined again in place
            continue
        if no in comment_at:
            col = comment_at[no]
            out.append(ind + ln[col:].strip())
            out.append(ln[:col].rstrip())
            i += 1
            continue
        m = _ASSIGN_RE.match(ln)
        if m:
            out += [f"{m['name']} = (", f"    {m['expr']}", ")"]
            i += 1
            continue
        m = _STR_LINE_RE.match(ln)
        if m:
            parts = _split_at(m["body"], LINE_MAX - len(m["ind"]) - 2)
            if parts is not None:
                out += [f'{m["ind"]}"{parts[0]} "', f'{m["ind"]}"{parts[1]}"{m["tail"]}']
                i += 1
                continue
        out.append(ln)  # left for the lead: ruff reports it
        i += 1
    return "\n".join(out)


# -- the run ------------------------------------------------------------------------------------

def plan_lines() -> list[str]:
    rows = [f"  {module_path(o)} -> {module_path(n)}" for o, n in MODULES.items()]
    rows += [f"  {o}/ -> {n}/" for o, n in DATA_DIRS.items()]
    rows += [f"  {o} -> {n}" for o, n in TESTS.items()]
    return rows


def text_files(root: Path) -> list[str]:
    out = []
    for f in sorted(git(root, "ls-files").split()):
        p = root / f
        if f in NO_REWRITE or p.suffix not in TEXT_SUFFIXES or not p.is_file():
            continue
        if p.suffix == "" and f not in {"Makefile"} and not f.startswith("tools/"):
            continue
        out.append(f)
    return out


def docstring_init(doc: str) -> str:
    paras = [textwrap.fill(p, LINE_MAX - 3) for p in doc.strip().split("\n\n")]
    body = "\n\n".join(paras)
    return f'"""{body}\n"""\n' if "\n" in body else f'"""{body}"""\n'


def relayout(root: Path) -> list[str]:
    """Move and rewrite; returns the files written."""
    for old, new in sorted(MODULES.items()):
        dst = root / module_path(new)
        dst.parent.mkdir(parents=True, exist_ok=True)
        git(root, "mv", module_path(old).as_posix(), module_path(new).as_posix())
    for old, new in sorted(DATA_DIRS.items()):
        (root / new).parent.mkdir(parents=True, exist_ok=True)
        git(root, "mv", old, new)
    for old, new in sorted(TESTS.items()):
        (root / new).parent.mkdir(parents=True, exist_ok=True)
        git(root, "mv", old, new)

    rewrite = build_rewriter()
    new_of = {module_path(n).as_posix(): module_path(o).as_posix() for o, n in MODULES.items()}
    new_of.update({n: o for o, n in TESTS.items()})
    written = []
    for f in text_files(root):
        p = root / f
        try:
            text = p.read_text()
        except UnicodeDecodeError:
            continue
        new = rewrite(text)
        if f in new_of:
            new = fix_depth(new, new_of[f], f)
            if f.startswith("twin/"):
                new = fix_params_dir(new, f)
        if f.endswith(".py") and new != text:
            new = reflow(new, text)
        if new != text:
            p.write_text(new)
            written.append(f)
    # the new packages' docstrings come after the rewrite: they name packages, not old modules
    created = []
    for pkg, doc in sorted(PACKAGES.items()):
        init = root / init_path(pkg)
        init.parent.mkdir(parents=True, exist_ok=True)
        init.write_text(docstring_init(doc))
        created.append(init.relative_to(root).as_posix())
    for d in TEST_PACKAGES:
        init = root / d / "__init__.py"
        init.parent.mkdir(parents=True, exist_ok=True)
        init.write_text(f'"""Tests of {d.removeprefix("tests/").replace("/", ".")}."""\n')
        created.append(init.relative_to(root).as_posix())
    git(root, "add", "--", *created)
    for f, pattern, repl in RULES:
        p = root / f
        text = p.read_text()
        new, n = re.subn(pattern, repl, text, flags=re.M)
        if n == 0:
            raise RelayoutError(f"rule for {f} matched nothing: {pattern!r} (update RULES)")
        p.write_text(new)
        written.append(f)
    for patch in sorted((root / PATCH_DIR).glob("*.patch")):
        git(root, "apply", "--3way", "--whitespace=nowarn", patch.relative_to(root).as_posix())
        written += git(root, "diff", "--name-only", "HEAD").split()
    py = sorted({f for f in written if f.endswith(".py")} | {f for f in created})
    if py:
        r = subprocess.run([sys.executable, "-m", "ruff", "check", "--quiet", "--select", "I",
                            "--fix", "--exit-zero", *py], cwd=root, capture_output=True,
                           text=True, check=False)
        if r.returncode != 0:
            raise RelayoutError(f"ruff --select I --fix failed: {r.stderr.strip()}")
    git(root, "add", "-A", "--", ".")
    return sorted(set(written) | set(created))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tools/relayout.py", description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="only check the tree against the tables and print the plan")
    ap.add_argument("--root", type=Path, default=Path.cwd(), help="repo root (default: .)")
    args = ap.parse_args(argv)
    root: Path = args.root.resolve()
    try:
        st = state(root)
        if st == "new":
            print("relayout: the tree is in the target layout already; nothing to do")
            return 0
        if args.check:
            print("relayout: the tree matches the tables; the plan:")
            print("\n".join(plan_lines()))
            return 0
        if git(root, "status", "--porcelain", "--untracked-files=no").strip():
            raise RelayoutError("the work tree has uncommitted changes; commit or stash first")
        files = relayout(root)
    except RelayoutError as exc:
        print(f"relayout: error: {exc}", file=sys.stderr)
        return 1
    print(f"relayout: moved {len(MODULES)} modules, {len(DATA_DIRS)} data folder(s) and "
          f"{len(TESTS)} test files; {len(files)} files written (staged, not committed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
