"""The PNG writer the clunk, sweep-map and identification reports share."""

from __future__ import annotations

from pathlib import Path

import pytest
from matplotlib.figure import Figure

from twin.errors import OutputError
from twin.views.report.png import save_png

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_the_figure_is_written_as_png(tmp_path: Path) -> None:
    fig = Figure(figsize=(1.0, 1.0))
    fig.add_subplot().plot([0.0, 1.0], [1.0, 0.0])
    out = save_png(fig, tmp_path / "a.png", dpi=20)
    assert out == tmp_path / "a.png"
    assert out.read_bytes().startswith(PNG_SIGNATURE)


def test_an_unwritable_path_is_an_output_error_naming_the_file_and_what(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match=r"file/m\.png: cannot write the map: "):
        save_png(Figure(), blocker / "m.png", dpi=20, what="the map")
    assert blocker.read_text() == "x"
