"""Time-history panels of the PNG report: twist overlays and clearance gaps (see
twin.views.report.sheet).

Helpers here read the run's dicts defensively: any value may be missing, None or NaN, and a
panel then says so instead of failing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.transforms import blended_transform_factory
from numpy.typing import NDArray

from twin.analysis.comparison import Crossing, LashComparison
from twin.analysis.testrun import TestRun

FloatArray = NDArray[np.float64]

MEASURED_COLOUR = "#1f4e9c"
SIMULATED_COLOUR = "#d62728"
RESIDUAL_COLOUR = "#9a9a9a"
EVENT_COLOUR = "#8e44ad"
CLEARANCE_COLOURS = {"parking_pawl": "#e07b00", "final_drive": "#2a9d3f"}
CLEARANCES: tuple[str, ...] = ("parking_pawl", "final_drive")
CHANNEL_TITLES = {
    "axle_left": "Left axle twist",
    "axle_right": "Right axle twist",
    "output_shaft": "Output shaft twist",
}
CLEARANCE_TITLES = {"parking_pawl": "Parking pawl", "final_drive": "Final drive"}
SHORT_TITLES = {"parking_pawl": "pawl", "final_drive": "final drive"}
EVENT_TITLES = {"release_raw": "release, 50 Hz status edge", "gaps": "frames lost"}


def grid_on(ax: Axes) -> None:
    """The light grid every panel uses."""
    ax.grid(True, color="0.88", linewidth=0.6)


# --- reading the run -------------------------------------------------------------------------

def get(d: Any, *keys: str) -> Any:
    """``d[k1][k2]...`` or None where any level is missing or not a mapping."""
    for k in keys:
        if not isinstance(d, Mapping):
            return None
        d = d.get(k)
    return d


def num(v: Any) -> float:
    """A finite float or NaN (None, strings, bools and NaN all give NaN)."""
    if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
        return math.nan
    f = float(v)
    return f if math.isfinite(f) else math.nan


def fmt(v: Any, spec: str = ".3g", unit: str = "", scale: float = 1.0) -> str:
    """``v`` formatted, or ``n/a`` when it is not a finite number."""
    f = num(v)
    if math.isnan(f):
        return "n/a"
    return f"{f * scale:{spec}}{unit}"


def values(v: Any) -> FloatArray:
    """A list of numbers (None/NaN allowed) as a float array, shape (k,); junk gives (0,)."""
    if not isinstance(v, Sequence | np.ndarray) or isinstance(v, str | bytes):
        return np.zeros(0)
    return np.array([num(x) for x in v], dtype=np.float64)


def flags(v: Any, n: int) -> NDArray[np.bool_]:
    """A list of booleans of length ``n``, shape (n,); anything else gives all False."""
    if not isinstance(v, Sequence) or isinstance(v, str | bytes) or len(v) != n:
        return np.zeros(n, dtype=bool)
    return np.array([x is True for x in v], dtype=bool)


def channel(d: Any, ch: str, n: int) -> FloatArray | None:
    """Channel ``ch`` of a twist/gap dict as a float array of the record's length, or None."""
    a = d.get(ch) if isinstance(d, Mapping) else None
    if a is None:
        return None
    try:
        arr = np.asarray(a, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return None
    if arr.size != n or not np.any(np.isfinite(arr)):
        return None
    return arr


def crossings_of(lash: LashComparison | None) -> list[Crossing]:
    """The measured lash crossings that carry a finite time."""
    if lash is None or lash.measured is None:
        return []
    return [c for c in lash.measured.crossings if not math.isnan(num(c.t_s))]


def no_data(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center",
            fontsize=10, color="0.4", style="italic")


# --- twist -----------------------------------------------------------------------------------

def twist_panel(ax: Axes, run: TestRun, ch: str, t_s: FloatArray,
                crossings: list[Crossing], *, zoom: bool = False) -> None:
    """Measured and simulated twist of ``ch`` in mrad, residual faint behind them."""
    n = t_s.size
    meas = channel(run.measured_rad, ch, n)
    sim = channel(run.simulated_rad, ch, n)
    grid_on(ax)
    ax.axhline(0.0, color="0.6", linewidth=0.5)
    if not zoom:  # the zoom column shares the row's label
        ax.set_ylabel(f"{CHANNEL_TITLES.get(ch, ch)}\n(mrad)")
    if meas is not None and sim is not None:
        ax.plot(t_s, (meas - sim) * 1e3, color=RESIDUAL_COLOUR, linewidth=0.6, alpha=0.55,
                gid=f"residual:{ch}", label="residual (meas. - sim.)")
    if meas is not None:
        ax.plot(t_s, meas * 1e3, color=MEASURED_COLOUR, linewidth=1.0, gid=f"measured:{ch}",
                label="measured")
    if sim is not None:
        ax.plot(t_s, sim * 1e3, color=SIMULATED_COLOUR, linewidth=1.0, linestyle="--",
                gid=f"simulated:{ch}", label="simulated (twin)")
    if meas is None and sim is None:
        no_data(ax, f"{ch}: no measured or simulated data")
    elif meas is None or sim is None:
        ax.text(0.99, 0.04, f"no {'measured' if meas is None else 'simulated'} data",
                transform=ax.transAxes, ha="right", fontsize=8, color="0.4", style="italic")
    if meas is not None and crossings:
        _crossing_marks(ax, t_s, meas * 1e3, crossings, ch)


def _crossing_marks(ax: Axes, t_s: FloatArray, meas_mrad: FloatArray,
                    crossings: list[Crossing], ch: str) -> None:
    ok = np.isfinite(meas_mrad) & np.isfinite(t_s)
    if ok.sum() < 2:
        return
    ts = np.array([c.t_s for c in crossings])
    ys = np.interp(ts, t_s[ok], meas_mrad[ok])
    # an invisible line holds every crossing for readers of the figure; scatters draw them
    ax.plot(ts, ys, linestyle="none", marker="none", gid=f"crossings:{ch}")
    for element, colour in CLEARANCE_COLOURS.items():
        for kind, marker in (("separation", "v"), ("contact", "^")):
            m = np.array([c.element == element and c.kind == kind for c in crossings])
            if m.any():
                ax.scatter(ts[m], ys[m], marker=marker, s=34, zorder=5, color=colour,
                           edgecolors="black", linewidths=0.5)


def crossing_handles(crossings: list[Crossing]) -> list[Line2D]:
    """Legend entries for the measured crossing markers present."""
    handles = []
    for element, colour in CLEARANCE_COLOURS.items():
        for kind, marker in (("separation", "v"), ("contact", "^")):
            if any(c.element == element and c.kind == kind for c in crossings):
                handles.append(Line2D([], [], linestyle="none", marker=marker, color=colour,
                                      markeredgecolor="black", markeredgewidth=0.5,
                                      label=f"{SHORT_TITLES[element]} "
                                            f"{'opens' if kind == 'separation' else 'closes'}"
                                            " (measured)"))
    return handles


# --- clearances ------------------------------------------------------------------------------

def gap_panel(ax: Axes, run: TestRun, name: str, t_s: FloatArray,
              crossings: list[Crossing], *, zoom: bool) -> None:
    """Simulated displacement x across clearance ``name`` (mm) in its shaded lash band.

    The contact law is k (x - s lash/2), so the clearance is open while |x| < lash/2; impacts
    are drawn on the flank they close, measured crossings as ticks at the top.
    """
    colour = CLEARANCE_COLOURS.get(name, "0.3")
    title = CLEARANCE_TITLES.get(name, name)
    grid_on(ax)
    if not zoom:
        ax.set_ylabel(f"{title}\ngap x (mm)")
    lash_m = num(run.lash_m.get(name) if isinstance(run.lash_m, Mapping) else None)
    if not math.isnan(lash_m):
        half_mm = 0.5 * lash_m * 1e3
        band = ax.axhspan(-half_mm, half_mm, color=colour, alpha=0.12, linewidth=0,
                          label=f"lash {lash_m * 1e3:.2f} mm: open while |x| < lash/2")
        band.set_gid(f"lash_band:{name}")
        for s in (-1, 1):
            ax.axhline(s * half_mm, color=colour, linewidth=0.7, alpha=0.7)
    gap = channel(run.gaps_m, name, t_s.size)
    if gap is not None:
        ax.plot(t_s, gap * 1e3, color=colour, linewidth=1.0, gid=f"gap:{name}",
                label="simulated gap")
    else:
        no_data(ax, f"{title}: no simulated gap")
    impacts = [i for i in run.impacts if i.element == name]
    if impacts and not math.isnan(lash_m):
        ti = np.array([(i.t_ns - run.release_t_ns) * 1e-9 for i in impacts])
        yi = np.array([np.sign(i.side) * 0.5 * lash_m * 1e3 for i in impacts])
        ax.plot(ti, yi, linestyle="none", marker="o", markersize=4, markerfacecolor="white",
                markeredgecolor="black", markeredgewidth=0.8, zorder=5, gid=f"impacts:{name}",
                label=f"simulated impacts: {len(impacts)}")
    mine = [c for c in crossings if c.element == name]
    if mine:
        tc = np.array([c.t_s for c in mine])
        ax.plot(tc, np.full(tc.size, 0.93), linestyle="none", marker="|", markersize=12,
                markeredgewidth=1.6, color="black",
                transform=blended_transform_factory(ax.transData, ax.transAxes),
                gid=f"measured_crossings:{name}", label=f"measured crossings: {len(mine)}")
    if not zoom:
        # counts always in the legend, "none" included, so the panel reads without markers
        handles, _ = ax.get_legend_handles_labels()
        if not impacts:
            handles.append(Line2D([], [], linestyle="none", marker="o", markerfacecolor="white",
                                  markeredgecolor="black", label="simulated impacts: none"))
        if not mine:
            handles.append(Line2D([], [], linestyle="none", marker="|", color="black",
                                  label="measured crossings: none"))
        if math.isnan(lash_m):
            handles.insert(0, Line2D([], [], linestyle="none", label="lash: n/a"))
        ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=8,
                  ncol=len(handles), frameon=False, borderaxespad=0.1, columnspacing=1.5)
    _fit_gap_y(ax, gap, lash_m)


def _fit_gap_y(ax: Axes, gap: FloatArray | None, lash_m: float) -> None:
    lo, hi = math.inf, -math.inf
    if gap is not None:
        g = gap[np.isfinite(gap)] * 1e3
        if g.size:
            lo, hi = float(g.min()), float(g.max())
    if not math.isnan(lash_m):
        half = 0.5 * lash_m * 1e3
        lo, hi = min(lo, -half), max(hi, half)
    if math.isfinite(lo) and math.isfinite(hi) and hi > lo:
        pad = 0.15 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)


# --- marks and limits ------------------------------------------------------------------------

def event_marks(ax: Axes, run: TestRun) -> None:
    """Release (t = 0), trigger and other recorded events as vertical lines."""
    ax.axvline(0.0, color="black", linewidth=0.9, alpha=0.8, label="release (t = 0)")
    if run.trigger_t_ns is not None:
        tt = (run.trigger_t_ns - run.release_t_ns) * 1e-9
        ax.axvline(tt, color="black", linewidth=0.9, linestyle=":", label="trigger")
    seen: set[str] = set()
    for e in run.events:
        if e.kind in ("release", "trigger", "start", "stop"):
            continue
        label = None if e.kind in seen else EVENT_TITLES.get(e.kind, e.kind)
        seen.add(e.kind)
        ax.axvline((e.t_ns - run.release_t_ns) * 1e-9, color=EVENT_COLOUR, linewidth=0.7,
                   linestyle="-.", alpha=0.7, label=label)


def fit_y_to_window(ax: Axes, t0: float, t1: float) -> None:
    """Y limits from the data lines inside [t0, t1] (matplotlib scales to the whole line)."""
    lo, hi = math.inf, -math.inf
    for line in ax.get_lines():
        if line.get_transform() != ax.transData:
            continue
        x = np.asarray(line.get_xdata(), dtype=np.float64)
        y = np.asarray(line.get_ydata(), dtype=np.float64)
        if x.size != y.size:
            continue  # axhline/axvline carry two points in mixed coordinates
        m = (x >= t0) & (x <= t1) & np.isfinite(y)
        if m.any():
            lo, hi = min(lo, float(y[m].min())), max(hi, float(y[m].max()))
    if math.isfinite(lo) and hi > lo:
        pad = 0.1 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)
