"""A missing optional dependency: one line naming the extra, never a ModuleNotFoundError."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from daq.errors import DaqError
from daq.extras import MissingExtraError, require_extra
from rigtwin.cli import main

RECORDINGS = Path(__file__).resolve().parents[2] / "recordings"
ABSENT = "rigtwin_no_such_module_3f1c"  # really absent: import_module fails on it


def test_present_module_is_returned() -> None:
    assert require_extra("json", "none", "JSON") is json


def test_absent_module_names_the_extra() -> None:
    assert importlib.util.find_spec(ABSENT) is None
    with pytest.raises(MissingExtraError) as info:
        require_extra(ABSENT, "mf4", "MF4 export")
    err = info.value
    assert isinstance(err, DaqError) and isinstance(err.__cause__, ModuleNotFoundError)
    assert (err.what, err.module, err.extra) == ("MF4 export", ABSENT, "mf4")
    text = str(err)
    assert "MF4 export" in text and ABSENT in text and "pip install 'rigtwin[mf4]'" in text
    assert "\n" not in text


def test_absent_submodule_of_a_present_package() -> None:
    with pytest.raises(MissingExtraError, match=r"not installed.*rigtwin\[dask\]"):
        require_extra(f"json.{ABSENT}", "dask", "sweep --dask")


@pytest.mark.skipif(importlib.util.find_spec("asammdf") is not None,
                    reason="asammdf is installed here: MF4 export works")
def test_mf4_export_without_asammdf_says_which_extra(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.mf4"
    code = main(["export", str(RECORDINGS / "mass-release-1.mcap"), "--format", "mf4",
                 "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and not out.exists()
    assert err.count("\n") == 1 and err.startswith("rigtwin export: error: MF4 export needs")
    assert "rigtwin[mf4]" in err and "Traceback" not in err
