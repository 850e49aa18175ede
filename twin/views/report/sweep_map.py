"""PNG clunk map of a sweep table (matplotlib, Agg): a heat map over two parameters or lines over
one, with the clunk threshold drawn and named points (e.g. the paper's experiments) marked.

The threshold is the boundary of the ``clunk`` column (1 where the clunk clearance separates),
drawn as its 0.5 contour on a full grid; when the table has ``clunk_mass_kg`` and the x axis is
the released mass, the bisected threshold mass is drawn instead (exact, not grid-limited).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from numpy.typing import NDArray

from twin.errors import TwinError
from twin.views.report.png import save_png

MASS_PARAMS = ("mass_kg", "mass_left_kg", "mass_right_kg")


@dataclass(frozen=True)
class Mark:
    """A named point on the map (y ignored on a line plot)."""

    label: str
    x: float
    y: float | None = None


def _grid(x: NDArray[Any], y: NDArray[Any], z: NDArray[Any]
          ) -> tuple[NDArray[Any], NDArray[Any], NDArray[Any]] | None:
    """z on the full grid of the unique x and y values, or None when the points are scattered."""
    ux, uy = np.unique(x), np.unique(y)
    if ux.size * uy.size != x.size:
        return None
    zz = np.full((uy.size, ux.size), np.nan)
    zz[np.searchsorted(uy, y), np.searchsorted(ux, x)] = z
    return ux, uy, zz


def _threshold_2d(ax: Axes, t: Mapping[str, NDArray[Any]], xp: str, yp: str) -> None:
    x, y = t[xp], t[yp]
    if "clunk_mass_kg" in t and xp in MASS_PARAMS:
        uy = np.unique(y)
        m = np.array([np.nanmedian(t["clunk_mass_kg"][y == v]) for v in uy])
        ax.plot(m, uy, "r--", lw=2, label="clunk threshold (bisection)")
        return
    if "clunk" in t:
        g = _grid(x, y, t["clunk"])
        if g is not None and np.nanmin(g[2]) < 0.5 < np.nanmax(g[2]):
            ax.contour(g[0], g[1], g[2], levels=[0.5], colors="r", linewidths=2,
                       linestyles="--")
            ax.plot([], [], "r--", lw=2, label="clunk threshold")  # legend entry of the contour


def _marks(ax: Axes, marks: Sequence[Mark], two_d: bool) -> None:
    for m in marks:
        if two_d and m.y is None:
            continue
        y = m.y if two_d else None
        if y is None:
            ax.axvline(m.x, color="k", lw=0.8, ls=":")
            ax.annotate(m.label, (m.x, 1.0), xycoords=("data", "axes fraction"),
                        ha="center", va="bottom", fontsize=9)
        else:
            ax.plot([m.x], [y], "o", ms=10, mfc="none", mec="w", mew=2.5)
            ax.annotate(f"exp. {m.label}", (m.x, y), textcoords="offset points",
                        xytext=(8, 8), fontsize=10, fontweight="bold", color="w")


def write_sweep_map(path: Path | str, table: Mapping[str, NDArray[Any]], params: Sequence[str],
                    metric: str, marks: Sequence[Mark] = (), title: str = "") -> Path:
    """Write the map of ``metric`` over ``params`` (one or two of the table's parameters)."""
    out = Path(path)
    if not 1 <= len(params) <= 2:
        raise TwinError(f"--plot: maps are over one or two parameters, not {len(params)}")
    for name in (*params, metric):
        if name not in table:
            raise TwinError(f"--plot: the table has no column {name!r}")
    fig, ax = plt.subplots(figsize=(8.0, 6.0), constrained_layout=True)
    try:
        if len(params) == 2:
            _map(ax, fig, table, params[0], params[1], metric)
            _threshold_2d(ax, table, params[0], params[1])
        else:
            _lines(ax, table, params[0], metric)
        _marks(ax, marks, len(params) == 2)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc="lower right", fontsize=8)
        ax.set_title(title, fontsize=10)
        save_png(fig, out, dpi=110, what="the map")
    finally:
        plt.close(fig)
    return out


def _map(ax: Axes, fig: Any, t: Mapping[str, NDArray[Any]], xp: str, yp: str, metric: str
         ) -> None:
    x, y, z = t[xp], t[yp], t[metric]
    g = _grid(x, y, z)
    im: Any
    if g is not None:
        im = ax.pcolormesh(g[0], g[1], g[2], shading="nearest", cmap="viridis")
    else:
        im = ax.scatter(x, y, c=z, cmap="viridis", s=18)
    fig.colorbar(im, ax=ax, label=metric)
    ax.set_xlabel(xp)
    ax.set_ylabel(yp)


def _lines(ax: Axes, t: Mapping[str, NDArray[Any]], xp: str, metric: str) -> None:
    order = np.argsort(t[xp], kind="stable")
    x, z = t[xp][order], t[metric][order]
    ax.plot(x, z, "o-", ms=3, label=metric)
    ax.set_xlabel(xp)
    ax.set_ylabel(metric)
    if "clunk_mass_kg" in t and xp in MASS_PARAMS:
        ax.axvline(float(np.nanmedian(t["clunk_mass_kg"])), color="r", ls="--",
                   label="clunk threshold (bisection)")
    elif "clunk" in t:
        c = t["clunk"][order]
        k = np.flatnonzero(np.diff(c) > 0.5)
        if k.size:
            ax.axvline(0.5 * (x[k[0]] + x[k[0] + 1]), color="r", ls="--",
                       label="clunk threshold")
