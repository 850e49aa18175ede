"""Writing a report figure to its PNG: the one place that turns a failed write into an error."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from twin.errors import OutputError


def save_png(fig: Figure, out: Path, *, dpi: float, what: str = "the report") -> Path:
    """``fig.savefig(out, dpi=dpi)``; an OSError becomes an OutputError naming ``out`` and
    ``what`` was being written. The caller closes the figure."""
    try:
        fig.savefig(out, dpi=dpi)
    except OSError as exc:
        raise OutputError(f"{out}: cannot write {what}: {exc.strerror or exc}") from exc
    return out
