"""Structure pieces for a user's rig (twin/model/structure.py) and ``rigtwin model params``."""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rigtwin.cli import main
from twin.errors import ModelError
from twin.identify.params import write_params
from twin.model.modal import default_state, undamped_modes
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml
from twin.model.structure import SPLINE, STRUCTURES, TYRE_STIFFENING, with_structure
from twin.model.system import System
from twin.powertrain.models import get_model


def _model(doc: dict[str, Any], path: Path) -> System:
    return get_model("rig", write_params(path, doc))


def test_each_piece_adds_what_it_says_and_the_file_loads(tmp_path: Path) -> None:
    doc = read_toml(DEFAULT_RIG_PARAMS)
    base = get_model("rig", DEFAULT_RIG_PARAMS)
    split = _model(with_structure(doc, ["split-rollers"]), tmp_path / "split.toml")
    assert split.n_dof == base.n_dof + 1  # one flywheel half per side
    # two first modes (one per roller), close together: the shaft between them is soft
    w2, _, n_rigid = undamped_modes(split.inertia_kgm2,
                                    split.contact_stiffness(default_state(split)))
    hz = np.sqrt(w2[n_rigid:n_rigid + 2]) / (2 * math.pi)
    assert 0 < hz[1] - hz[0] < 0.1 and 1.0 < hz[0] < 2.0
    splines = _model(with_structure(doc, ["splines"]), tmp_path / "splines.toml")
    assert splines.n_dof == base.n_dof + 2  # a side-gear part per spline
    names = [c.name for c in splines.clearances]
    for side in ("left", "right"):
        c = splines.clearances[names.index(f"spline_{side}")]
        assert c.counts_impacts
    tyre = _model(with_structure(doc, ["stiffening-tyre"]), tmp_path / "tyre.toml")
    kinks = [c for c in tyre.clearances if not c.counts_impacts]  # stiffness kinks, no clunks
    assert len(kinks) == 2 and tyre.n_dof == base.n_dof
    every = with_structure(doc, list(STRUCTURES))
    assert every["tyre_stiffening"] == TYRE_STIFFENING
    assert [c["lash_deg"] for c in every["extra_clearance"]] == [SPLINE["lash_deg"]] * 2
    assert _model(every, tmp_path / "all.toml").n_dof == base.n_dof + 3


def test_pieces_keep_what_the_document_declares_and_leave_it_untouched() -> None:
    doc = read_toml(DEFAULT_RIG_PARAMS)
    doc["stiffness"]["flywheel_shaft_nm_per_rad"] = 5.0
    once = with_structure(doc, ["split-rollers", "splines", "splines"])
    assert once == with_structure(once, ["split-rollers", "splines"])  # applied twice: once
    assert once["stiffness"]["flywheel_shaft_nm_per_rad"] == 5.0
    assert "extra_clearance" not in doc  # the caller's document untouched
    with pytest.raises(ModelError, match="'flexplate': not one of split-rollers"):
        with_structure(doc, ["splines", "flexplate"])


def test_cli_writes_a_start_file_and_refuses_to_overwrite(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "start.toml"
    argv = ["model", "params", "--with", "split-rollers,splines", "-o", str(out)]
    assert main(argv) == 0
    doc = tomllib.loads(out.read_text())
    assert doc["stiffness"]["flywheel_shaft_nm_per_rad"] > 0
    assert {c["name"] for c in doc["extra_clearance"]} == {"spline_left", "spline_right"}
    assert "tyre_stiffening" not in doc
    get_model("rig", out)
    capsys.readouterr()
    assert main(argv) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["model", "params", "--with", "nope", "-o", str(tmp_path / "x.toml")]) == 1
    err = capsys.readouterr().err
    assert "'nope'" in err and err.count("\n") == 1 and not (tmp_path / "x.toml").exists()
    # a start the model does not load is refused before anything is written
    bad = tmp_path / "bad.toml"
    text = DEFAULT_RIG_PARAMS.read_text()
    bad.write_text(re.sub(r"(?m)^axle_left_nm_per_rad = .*$", "axle_left_nm_per_rad = -1.0",
                          text))
    assert bad.read_text() != text
    assert main(["model", "params", "--params", str(bad), "-o", str(tmp_path / "y.toml")]) == 1
    assert "axle_left" in capsys.readouterr().err and not list(tmp_path.glob("*y.toml*"))
