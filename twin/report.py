"""PNG test report: one sheet per test, measured against the twin (the paper's figures 18-21).

:func:`write_report` draws a :class:`~twin.testrun.TestRun` on one A3-landscape page:

* a title block: test, experiment, masses, arm, source recording, model and the sensor
  calibration (gains, offsets and where they came from);
* measured and simulated twist of the left axle, right axle and output shaft in mrad against
  time from release, the residual faint behind them, over the whole record and zoomed on the
  first 0.6 s where the clunk happens; measured lash crossings marked on the measured traces;
* the relative displacement across the parking pawl and the final drive with the lash band
  shaded, simulated impacts marked on the flanks and measured crossings as ticks;
* first-mode frequency per half cycle and damping ratio per cycle, measured and simulated,
  against the model's modal frequency (figure 19);
* a table of NRMSE per channel and the axle modes, and a line on the lash crossings.

Every metric may be missing, None or NaN (no crossings in experiment I, a channel without
data): the sheet then says ``n/a`` / ``none`` and still renders. Only the object-oriented
matplotlib API is used (no pyplot), so nothing leaks into global figure state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from matplotlib.transforms import Bbox, blended_transform_factory
from numpy.typing import NDArray

from twin.errors import TwinError
from twin.testrun import TWIST_CHANNELS, TestRun

FloatArray = NDArray[np.float64]

#: A3 landscape (about 420 x 297 mm) at 150 dpi: 2475 x 1752 pixels.
PAGE_SIZE_IN: tuple[float, float] = (16.5, 11.68)
DPI = 150
PAGE_PX: tuple[int, int] = (2475, 1752)
#: Zoom window on the first part of the response, where the lash is crossed (s from release).
ZOOM_S: tuple[float, float] = (-0.05, 0.6)

MEASURED_COLOUR = "#1f4e9c"
SIMULATED_COLOUR = "#d62728"
RESIDUAL_COLOUR = "#9a9a9a"
CLEARANCE_COLOURS = {"parking_pawl": "#e07b00", "final_drive": "#2a9d3f"}
CLEARANCES: tuple[str, ...] = ("parking_pawl", "final_drive")

CHANNEL_TITLES = {
    "axle_left": "Left axle twist",
    "axle_right": "Right axle twist",
    "output_shaft": "Output shaft twist",
}
CLEARANCE_TITLES = {"parking_pawl": "Parking pawl", "final_drive": "Final drive"}
EXPERIMENT_TITLES = {
    "mass-release-1": "Experiment I: mass release, no clunk",
    "mass-release-2": "Experiment II: mass release with clunk",
    "rocking": "Experiment III: rocking, then free",
}


class ReportError(TwinError):
    """The report could not be written (message names the file)."""


def write_report(path: str | Path, run: TestRun) -> Path:
    """Draw ``run`` on one A3-landscape sheet and save it as a PNG.

    Parameters
    ----------
    path : file to write; its folder is created when missing
    run : the test, measured and simulated on the measured timestamps

    Returns
    -------
    Path of the written PNG.
    """
    out = Path(path)
    fig = build_figure(run)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        FigureCanvasAgg(fig).print_png(str(out))
    except OSError as exc:
        raise ReportError(f"cannot write report {out}: {exc}") from exc
    return out


def build_figure(run: TestRun) -> Figure:
    """The report as a matplotlib Figure (not saved); artists carry ``gid`` tags for tests.

    Tags: axes labels ``twist:<ch>``, ``zoom:<ch>``, ``gap:<clearance>``, ``zoomgap:<clearance>``,
    ``first_mode_hz``, ``first_mode_damping``; lines ``measured:<ch>``, ``simulated:<ch>``,
    ``residual:<ch>``, ``crossings:<ch>``, ``gap:<clearance>``, ``impacts:<clearance>``,
    ``measured_crossings:<clearance>``, ``hz:measured|simulated``, ``damping:measured|simulated``,
    ``model_hz``; patches ``lash_band:<clearance>``.
    """
    fig = Figure(figsize=PAGE_SIZE_IN, dpi=DPI, layout=None)
    fig.patch.set_facecolor("white")
    grid = fig.add_gridspec(
        6, 3, left=0.05, right=0.985, bottom=0.05, top=0.80, hspace=0.3, wspace=0.16,
        width_ratios=[2.2, 0.95, 1.4], height_ratios=[1, 1, 1, 0.72, 0.72, 0.05],
    )
    t_s = _time_s(run)
    comparison = run.comparison if isinstance(run.comparison, Mapping) else {}
    crossings = _crossings(_get(comparison, "lash", "measured", "crossings"))

    full_axes: list[Axes] = []
    zoom_axes: list[Axes] = []
    for row, ch in enumerate(TWIST_CHANNELS):
        ax = fig.add_subplot(grid[row, 0], sharex=full_axes[0] if full_axes else None)
        zx = fig.add_subplot(grid[row, 1], sharex=zoom_axes[0] if zoom_axes else None)
        ax.set_label(f"twist:{ch}")
        zx.set_label(f"zoom:{ch}")
        for a, zoom in ((ax, False), (zx, True)):
            _twist_panel(a, run, ch, t_s, crossings, zoom=zoom, legend=(row == 0))
        full_axes.append(ax)
        zoom_axes.append(zx)
    for k, name in enumerate(CLEARANCES):
        row = 3 + k
        ax = fig.add_subplot(grid[row, 0], sharex=full_axes[0])
        zx = fig.add_subplot(grid[row, 1], sharex=zoom_axes[0])
        ax.set_label(f"gap:{name}")
        zx.set_label(f"zoomgap:{name}")
        for a, zoom in ((ax, False), (zx, True)):
            _gap_panel(a, run, name, t_s, crossings, zoom=zoom)
        full_axes.append(ax)
        zoom_axes.append(zx)

    for axes in (full_axes, zoom_axes):
        for a in axes[:-1]:
            a.tick_params(labelbottom=False)
        axes[-1].set_xlabel("time from release (s)")
        for a in axes:
            _event_marks(a, run)
    _x_limits(full_axes[0], t_s)
    zoom_axes[0].set_xlim(*ZOOM_S)
    for a in zoom_axes:
        _fit_y_to_window(a, *ZOOM_S)
    zoom_axes[0].set_title(f"Zoom on {ZOOM_S[0]:g} .. {ZOOM_S[1]:g} s: the clunk", fontsize=10,
                           loc="left")
    full_axes[0].legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=8, ncol=6,
                        frameon=False, borderaxespad=0.1, handlelength=2.5)

    sub = grid[0:5, 2].subgridspec(4, 1, hspace=0.45, height_ratios=[1.0, 1.0, 0.08, 1.45])
    hz_ax = fig.add_subplot(sub[0])
    zeta_ax = fig.add_subplot(sub[1])
    table_ax = fig.add_subplot(sub[3])
    _first_mode_panels(hz_ax, zeta_ax, comparison.get("first_mode"))
    _metrics_table(table_ax, run, comparison)
    _title_block(fig, run)
    return fig


# --- small helpers -------------------------------------------------------------------------

def _get(d: Any, *keys: str) -> Any:
    """``d[k1][k2]...`` or None where any level is missing or not a mapping."""
    for k in keys:
        if not isinstance(d, Mapping):
            return None
        d = d.get(k)
    return d


def _num(v: Any) -> float:
    """A finite float or NaN (None, strings, bools and NaN all give NaN)."""
    if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
        return math.nan
    f = float(v)
    return f if math.isfinite(f) else math.nan


def _fmt(v: Any, spec: str = ".3g", unit: str = "", scale: float = 1.0) -> str:
    f = _num(v)
    if math.isnan(f):
        return "n/a"
    return f"{f * scale:{spec}}{unit}"


def _values(v: Any) -> FloatArray:
    """A list of numbers (None/NaN allowed) as a float array, shape (k,); junk gives (0,)."""
    if not isinstance(v, Sequence | np.ndarray) or isinstance(v, str | bytes):
        return np.zeros(0)
    return np.array([_num(x) for x in v], dtype=np.float64)


def _channel(d: Mapping[str, Any], ch: str, n: int) -> FloatArray | None:
    """Channel ``ch`` of a twist/gap dict as a float array of the record's length, or None."""
    a = d.get(ch) if isinstance(d, Mapping) else None
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64).ravel()
    if arr.size != n or not np.any(np.isfinite(arr)):
        return None
    return arr


def _time_s(run: TestRun) -> FloatArray:
    try:
        t = np.asarray(run.t_s, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return np.zeros(0)
    return t


def _crossings(v: Any) -> list[dict[str, Any]]:
    if not isinstance(v, Sequence) or isinstance(v, str | bytes):
        return []
    out = []
    for c in v:
        if isinstance(c, Mapping) and not math.isnan(_num(c.get("t_s"))):
            out.append(dict(c))
    return out


def _no_data(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center",
            fontsize=10, color="0.4", style="italic")


# --- panels ----------------------------------------------------------------------------------

def _twist_panel(ax: Axes, run: TestRun, ch: str, t_s: FloatArray,
                 crossings: list[dict[str, Any]], *, zoom: bool, legend: bool) -> None:
    n = t_s.size
    meas = _channel(run.measured_rad, ch, n)
    sim = _channel(run.simulated_rad, ch, n)
    ax.grid(True, color="0.88", linewidth=0.6)
    ax.axhline(0.0, color="0.6", linewidth=0.5)
    ax.set_ylabel(f"{CHANNEL_TITLES.get(ch, ch)}\n(mrad)")
    if meas is not None and sim is not None:
        ax.plot(t_s, (meas - sim) * 1e3, color=RESIDUAL_COLOUR, linewidth=0.6, alpha=0.55,
                gid=f"residual:{ch}", label="residual")
    if meas is not None:
        ax.plot(t_s, meas * 1e3, color=MEASURED_COLOUR, linewidth=1.0, gid=f"measured:{ch}",
                label="measured")
    if sim is not None:
        ax.plot(t_s, sim * 1e3, color=SIMULATED_COLOUR, linewidth=1.0, linestyle="--",
                gid=f"simulated:{ch}", label="simulated")
    if meas is None and sim is None:
        _no_data(ax, f"{ch}: no measured or simulated data")
    elif meas is None or sim is None:
        missing = "measured" if meas is None else "simulated"
        ax.text(0.99, 0.04, f"no {missing} data", transform=ax.transAxes, ha="right",
                fontsize=8, color="0.4", style="italic")
    if meas is not None and crossings:
        _crossing_marks(ax, t_s, meas * 1e3, crossings, ch)
    if legend and zoom and meas is not None and crossings:
        ax.legend(handles=_crossing_handles(crossings), loc="upper right", fontsize=7,
                  framealpha=0.9, title="measured lash crossings", title_fontsize=7)


def _crossing_marks(ax: Axes, t_s: FloatArray, meas_mrad: FloatArray,
                    crossings: list[dict[str, Any]], ch: str) -> None:
    ok = np.isfinite(meas_mrad) & np.isfinite(t_s)
    if ok.sum() < 2:
        return
    ts = np.array([_num(c["t_s"]) for c in crossings])
    ys = np.interp(ts, t_s[ok], meas_mrad[ok])
    colours = [CLEARANCE_COLOURS.get(str(c.get("element")), "0.3") for c in crossings]
    contact = np.array([c.get("kind") == "contact" for c in crossings])
    # one invisible line carries all crossing positions for readers of the figure
    ax.plot(ts, ys, linestyle="none", marker="none", gid=f"crossings:{ch}")
    for mask, marker in ((~contact, "v"), (contact, "^")):
        if mask.any():
            ax.scatter(ts[mask], ys[mask], marker=marker, s=30, zorder=5,
                       c=[colours[i] for i in np.flatnonzero(mask)], edgecolors="black",
                       linewidths=0.4)


def _crossing_handles(crossings: list[dict[str, Any]]) -> list[Line2D]:
    handles = []
    elements = sorted({str(c.get("element")) for c in crossings})
    for e in elements:
        col = CLEARANCE_COLOURS.get(e, "0.3")
        for kind, marker in (("separation", "v"), ("contact", "^")):
            if any(c.get("element") == e and c.get("kind") == kind for c in crossings):
                handles.append(Line2D([], [], linestyle="none", marker=marker, color=col,
                                      markeredgecolor="black", markeredgewidth=0.4,
                                      label=f"{CLEARANCE_TITLES.get(e, e)} {kind}"))
    return handles


def _gap_panel(ax: Axes, run: TestRun, name: str, t_s: FloatArray,
               crossings: list[dict[str, Any]], *, zoom: bool) -> None:
    colour = CLEARANCE_COLOURS.get(name, "0.3")
    title = CLEARANCE_TITLES.get(name, name)
    ax.grid(True, color="0.88", linewidth=0.6)
    ax.set_ylabel(f"{title}\ngap x (mm)")
    lash_m = _num(run.lash_m.get(name) if isinstance(run.lash_m, Mapping) else None)
    if not math.isnan(lash_m):
        half_mm = 0.5 * lash_m * 1e3
        band = ax.axhspan(-half_mm, half_mm, color=colour, alpha=0.12, linewidth=0,
                          label="lash (open)")
        band.set_gid(f"lash_band:{name}")
        for s in (-1, 1):
            ax.axhline(s * half_mm, color=colour, linewidth=0.7, alpha=0.7)
    gap = _channel(run.gaps_m, name, t_s.size)
    if gap is not None:
        ax.plot(t_s, gap * 1e3, color=colour, linewidth=1.0, gid=f"gap:{name}",
                label="simulated gap")
    else:
        _no_data(ax, f"{title}: no simulated gap")
    impacts = [i for i in run.impacts if i.element == name]
    if impacts and not math.isnan(lash_m):
        ti = np.array([(i.t_ns - run.release_t_ns) * 1e-9 for i in impacts])
        yi = np.array([np.sign(i.side) * 0.5 * lash_m * 1e3 for i in impacts])
        ax.plot(ti, yi, linestyle="none", marker="o", markersize=4, markerfacecolor="white",
                markeredgecolor="black", markeredgewidth=0.8, zorder=5, gid=f"impacts:{name}",
                label=f"simulated impacts: {len(impacts)}")
    mine = [c for c in crossings if c.get("element") == name]
    if mine:
        tc = np.array([_num(c["t_s"]) for c in mine])
        ax.plot(tc, np.full(tc.size, 0.93), linestyle="none", marker="|", markersize=12,
                markeredgewidth=1.6, color="black",
                transform=blended_transform_factory(ax.transData, ax.transAxes),
                gid=f"measured_crossings:{name}", label=f"measured crossings: {len(mine)}")
    if not zoom:
        lash_txt = "n/a" if math.isnan(lash_m) else f"{lash_m * 1e3:.2f} mm"
        ax.set_title(f"{title} gap x (simulated), lash {lash_txt} shaded: open while "
                     "|x| < lash/2", fontsize=9.5, loc="left")
        # counts always in the legend, "none" included, so the panel reads without markers
        handles, _ = ax.get_legend_handles_labels()
        if not impacts:
            handles.append(Line2D([], [], linestyle="none", marker="o", markerfacecolor="white",
                                  markeredgecolor="black", label="simulated impacts: none"))
        if not mine:
            handles.append(Line2D([], [], linestyle="none", marker="|", color="black",
                                  label="measured crossings: none"))
        ax.legend(handles=handles, loc="lower right", fontsize=7.5, ncol=4, framealpha=0.9)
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
        pad = 0.18 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)


def _event_marks(ax: Axes, run: TestRun) -> None:
    """Release (t = 0), trigger and other recorded events (dropped frames) as vertical lines."""
    ax.axvline(0.0, color="black", linewidth=0.9, alpha=0.8, label="release")
    if run.trigger_t_ns is not None:
        tt = (run.trigger_t_ns - run.release_t_ns) * 1e-9
        ax.axvline(tt, color="black", linewidth=0.9, linestyle=":", label="trigger")
    others = [e for e in run.events if e.kind not in ("release", "trigger", "start", "stop")]
    for k, e in enumerate(others):
        ax.axvline((e.t_ns - run.release_t_ns) * 1e-9, color="#8e44ad", linewidth=0.6,
                   linestyle="-.", alpha=0.6, label=f"event: {e.kind}" if k == 0 else None)


def _x_limits(ax: Axes, t_s: FloatArray) -> None:
    t = t_s[np.isfinite(t_s)]
    if t.size >= 2 and t[-1] > t[0]:
        ax.set_xlim(float(t.min()), float(t.max()))
    else:
        ax.set_xlim(ZOOM_S[0], 3.0)


def _fit_y_to_window(ax: Axes, t0: float, t1: float) -> None:
    """Y limits from the data lines inside [t0, t1] (matplotlib scales to the whole line)."""
    lo, hi = math.inf, -math.inf
    for line in ax.get_lines():
        if line.get_transform() != ax.transData:
            continue
        x = np.asarray(line.get_xdata(), dtype=np.float64)
        y = np.asarray(line.get_ydata(), dtype=np.float64)
        m = (x >= t0) & (x <= t1) & np.isfinite(y)
        if m.any():
            lo, hi = min(lo, float(y[m].min())), max(hi, float(y[m].max()))
    if math.isfinite(lo) and hi > lo:
        pad = 0.1 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)


def _first_mode_panels(hz_ax: Axes, zeta_ax: Axes, fm: Any) -> None:
    hz_ax.set_label("first_mode_hz")
    zeta_ax.set_label("first_mode_damping")
    signal = _get(fm, "signal")
    model_hz = _num(_get(fm, "model_hz"))
    sig = CHANNEL_TITLES.get(str(signal), str(signal)).lower() if signal else "n/a"
    hz_ax.set_title(f"First mode frequency per half cycle ({sig})", fontsize=10, loc="left")
    zeta_ax.set_title(f"First mode damping ratio per cycle ({sig})", fontsize=10, loc="left")
    styles = {"measured": (MEASURED_COLOUR, "o", "-"), "simulated": (SIMULATED_COLOUR, "s", "--")}
    any_hz = any_zeta = False
    for side, (colour, marker, ls) in styles.items():
        hz = _values(_get(fm, side, "half_cycle_hz"))
        zeta = _values(_get(fm, side, "cycle_damping_ratio"))
        mean_hz = _fmt(_get(fm, side, "mean_hz"), ".3f", " Hz")
        mean_z = _fmt(_get(fm, side, "mean_damping_ratio"), ".1f", " %", 100.0)
        if np.isfinite(hz).any():
            any_hz = True
            hz_ax.plot(np.arange(1, hz.size + 1), hz, color=colour, marker=marker,
                       linestyle=ls, linewidth=1.0, markersize=5, gid=f"hz:{side}",
                       label=f"{side} (mean {mean_hz})")
        if np.isfinite(zeta).any():
            any_zeta = True
            zeta_ax.plot(np.arange(1, zeta.size + 1), zeta * 100.0, color=colour,
                         marker=marker, linestyle=ls, linewidth=1.0, markersize=5,
                         gid=f"damping:{side}", label=f"{side} (mean {mean_z})")
    if not math.isnan(model_hz):
        hz_ax.axhspan(0.95 * model_hz, 1.05 * model_hz, color="0.5", alpha=0.12, linewidth=0,
                      label="model +-5 %")
        hz_ax.axhline(model_hz, color="black", linewidth=0.9, linestyle=":", gid="model_hz",
                      label=f"model modal {model_hz:.3f} Hz")
    for ax, any_data, what, ylab, xlab in (
        (hz_ax, any_hz, "half cycles", "frequency (Hz)", "half cycle"),
        (zeta_ax, any_zeta, "cycles", "damping ratio (%)", "cycle"),
    ):
        ax.grid(True, color="0.88", linewidth=0.6)
        ax.set_ylabel(ylab)
        ax.set_xlabel(xlab)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if not any_data:
            _no_data(ax, f"n/a: no {what} found")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7.5, loc="best", framealpha=0.9)
    if not math.isnan(model_hz):
        _hz_limits(hz_ax, model_hz)


def _hz_limits(ax: Axes, model_hz: float) -> None:
    """Y range: the data and the model's +-5 % band, with room for the legend."""
    lo, hi = 0.93 * model_hz, 1.07 * model_hz
    for line in ax.get_lines():
        if str(line.get_gid()).startswith("hz:"):
            y = np.asarray(line.get_ydata(), dtype=np.float64)
            y = y[np.isfinite(y)]
            if y.size:
                lo, hi = min(lo, float(y.min())), max(hi, float(y.max()))
    ax.set_ylim(lo - 0.1 * (hi - lo), hi + 0.35 * (hi - lo))


def _metrics_table(ax: Axes, run: TestRun, comparison: Mapping[str, Any]) -> None:
    ax.axis("off")
    windows = _values(comparison.get("windows_s"))
    wins = [w for w in windows if not math.isnan(w)] or [1.0, 1.4]
    keys = [_window_key(comparison, w) for w in wins]
    header = ["channel", *[f"NRMSE\n{w:.1f} s" for w in wins], "measured\nHz (ζ)",
              "simulated\nHz (ζ)", "model\nHz"]
    rows = []
    for ch in TWIST_CHANNELS:
        nrmse = _get(comparison, "channels", ch, "nrmse")
        am = _get(comparison, "axle_mode", ch)
        row = [CHANNEL_TITLES.get(ch, ch).replace(" twist", "")]
        row += [_fmt(_get(nrmse, k), ".1f", " %", 100.0) for k in keys]
        for side in ("measured", "simulated"):
            hz = _fmt(_get(am, side, "hz"), ".2f")
            z = _fmt(_get(am, side, "damping_ratio"), ".1f", " %", 100.0)
            row.append("n/a" if hz == "n/a" and z == "n/a" else f"{hz} ({z})")
        row.append(_fmt(_get(am, "model_hz"), ".2f"))
        rows.append(row)
    fm = comparison.get("first_mode")
    row = ["first mode", *["" for _ in keys]]
    for side in ("measured", "simulated"):
        row.append(f"{_fmt(_get(fm, side, 'mean_hz'), '.3f')} "
                   f"({_fmt(_get(fm, side, 'mean_damping_ratio'), '.1f', ' %', 100.0)})")
    row.append(_fmt(_get(fm, "model_hz"), ".3f"))
    rows.append(row)
    widths = [0.2, *[0.11 for _ in keys], 0.22, 0.22, 0.1]
    table = ax.table(cellText=rows, colLabels=header, loc="upper center", cellLoc="center",
                     colWidths=widths, bbox=Bbox.from_bounds(0.0, 0.42, 1.0, 0.58))
    table.auto_set_font_size(False)
    table.set_fontsize(8.5)
    for (r, _c), cell in table.get_celld().items():
        cell.set_edgecolor("0.75")
        if r == 0:
            cell.set_facecolor("#e8edf5")
            cell.set_text_props(weight="bold")
    ax.set_title("NRMSE per channel; axle modes and first mode (mean)", fontsize=10,
                 loc="left")
    ax.text(0.0, 0.38, _lash_summary(comparison.get("lash")), transform=ax.transAxes,
            va="top", ha="left", fontsize=8.5, family="monospace", linespacing=1.45)


def _window_key(comparison: Mapping[str, Any], w: float) -> str:
    """The NRMSE dict key of window ``w`` ("1.0", "1.4"), found among the keys present."""
    for ch in TWIST_CHANNELS:
        nrmse = _get(comparison, "channels", ch, "nrmse")
        if isinstance(nrmse, Mapping):
            for k in nrmse:
                try:
                    if abs(float(k) - w) < 1e-9:
                        return str(k)
                except (TypeError, ValueError):
                    continue
    return f"{w:.1f}"


def _lash_summary(lash: Any) -> str:
    lines = ["Lash crossings      measured        simulated"]
    for label, fn in (
        ("parking pawl", lambda s: _count(s, "parking_pawl")),
        ("final drive", lambda s: _count(s, "final_drive")),
        ("first separation", lambda s: _fmt(_get(s, "first_separation_t_s"), ".3f", " s")),
        ("double-sided", lambda s: _yes_no(_get(s, "double_sided"))),
    ):
        m = fn(_get(lash, "measured"))
        s = fn(_get(lash, "simulated"))
        lines.append(f"{label:<18}  {m:<14}  {s}")
    return "\n".join(lines)


def _count(side: Any, element: str) -> str:
    c = _get(side, "count", element)
    f = _num(c)
    if math.isnan(f):
        return "n/a" if side is None or _get(side, "count") is None else "none"
    return "none" if f == 0 else f"{int(f)}"


def _yes_no(v: Any) -> str:
    return "yes" if v is True else "no" if v is False else "n/a"


# --- title block -----------------------------------------------------------------------------

def _title_block(fig: Figure, run: TestRun) -> None:
    exp = EXPERIMENT_TITLES.get(run.experiment, run.experiment or "unknown experiment")
    fig.text(0.045, 0.965, f"Test {run.test_id or 'n/a'}  -  {exp}", fontsize=17,
             weight="bold", va="top")
    fig.text(0.045, 0.928, "Driveline clunk rig: measured strain (calibrated to twist) against "
             "the digital twin, time from release", fontsize=10.5, color="0.3", va="top")
    setup = run.setup if isinstance(run.setup, Mapping) else {}
    masses = _masses(setup)
    arm = _fmt(setup.get("arm_length_m"), ".2f", " m")
    tm = _fmt(setup.get("mean_load_torque_nm"), ".1f", " N m")
    solver = setup.get("solver")
    t = _time_s(run)
    rate = _rate_hz(t)
    trig = ("n/a" if run.trigger_t_ns is None
            else f"{(run.trigger_t_ns - run.release_t_ns) * 1e-6:+.1f} ms")
    left = [
        f"masses L / R: {masses}    arm: {arm}    mean load T_M: {tm}",
        f"model: {run.model}" + (f"  (solver {solver})" if solver else ""),
        f"source: {_short(run.source, 70)}",
        f"samples: {t.size} at {rate}    record {_span(t)}    trigger vs release: {trig}",
    ]
    fig.text(0.045, 0.905, "\n".join(left), fontsize=9.5, va="top", linespacing=1.5,
             family="monospace")
    fig.text(0.55, 0.965, _calibration_text(run.calibration), fontsize=8.5, va="top",
             family="monospace", linespacing=1.4)


def _masses(setup: Mapping[str, Any]) -> str:
    pair = setup.get("masses_kg")
    if isinstance(pair, Sequence) and not isinstance(pair, str) and len(pair) == 2:
        ml, mr = pair[0], pair[1]
    else:
        ml, mr = setup.get("mass_left_kg"), setup.get("mass_right_kg")
    return f"{_fmt(ml, '.1f')} / {_fmt(mr, '.1f')} kg"


def _rate_hz(t: FloatArray) -> str:
    d = np.diff(t[np.isfinite(t)])
    d = d[d > 0]
    return "n/a" if d.size == 0 else f"{1.0 / float(np.median(d)):.0f} Hz"


def _span(t: FloatArray) -> str:
    t = t[np.isfinite(t)]
    return "n/a" if t.size == 0 else f"{t.min():+.2f} .. {t.max():+.2f} s"


def _short(s: str, n: int) -> str:
    s = str(s)
    return s if len(s) <= n else "..." + s[-(n - 3):]


def _calibration_text(cal: Any) -> str:
    """Gains, offsets and their source, one line per channel (layout-agnostic reading)."""
    entries = _calibration_entries(cal)
    src = cal.get("source") if isinstance(cal, Mapping) else None
    lines = ["Calibration, strain bridge -> twist"
             + (f" (sensor map: {_short(str(src), 40)})" if src else "")]
    if not entries:
        return "\n".join([*lines, "  n/a: no calibration recorded"])
    lines.append(f"  {'channel':<13}{'signal':<17}{'gain mV/rad':>12}{'offset mV':>11}  source")
    for ch, e in entries:
        lines.append(
            f"  {ch:<13}{_short(str(e.get('signal', 'n/a')), 16):<17}"
            f"{_fmt(e.get('gain_mv_per_rad'), '.4g'):>12}{_fmt(e.get('offset_mv'), '.4g'):>11}"
            f"  {_short(str(e.get('source', 'n/a')), 34)}"
        )
    return "\n".join(lines)


def _calibration_entries(cal: Any) -> list[tuple[str, Mapping[str, Any]]]:
    if not isinstance(cal, Mapping):
        return []
    inner = cal.get("channels", cal)
    out: list[tuple[str, Mapping[str, Any]]] = []
    if isinstance(inner, Mapping):
        for k, v in inner.items():
            if isinstance(v, Mapping):
                out.append((str(v.get("channel", k)), v))
    elif isinstance(inner, Sequence) and not isinstance(inner, str):
        for v in inner:
            if isinstance(v, Mapping):
                out.append((str(v.get("channel", "?")), v))
    order = {ch: i for i, ch in enumerate(TWIST_CHANNELS)}
    out.sort(key=lambda e: order.get(e[0], len(order)))
    return out
