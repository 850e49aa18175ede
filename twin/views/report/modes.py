"""Modal panels of the PNG report: first mode per half cycle / cycle, and the metrics table.

The numbers come from ``TestRun.comparison`` (:class:`twin.analysis.comparison.Comparison`);
nothing is recomputed here. Half cycles that overlap a lash passage (``half_cycle_in_lash``) are
drawn hollow: the linear first mode exists only while the lashes are closed, so their values are not
estimates of it and are kept out of the axis range (points beyond it sit on the edge with their
value written beside them).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.transforms import Bbox
from numpy.typing import NDArray

from twin.analysis.comparison import Comparison, CycleFit, FirstMode, LashComparison, LashPassages
from twin.analysis.testrun import TWIST_CHANNELS
from twin.views.report.panels import (
    CHANNEL_TITLES,
    MEASURED_COLOUR,
    SIMULATED_COLOUR,
    FloatArray,
    flags,
    fmt,
    grid_on,
    no_data,
    num,
    values,
)

#: x, y, lash flags, colour of one plotted series
_Series = tuple[FloatArray, FloatArray, NDArray[np.bool_], str]

SIDES = {"measured": (MEASURED_COLOUR, "o", "-"), "simulated": (SIMULATED_COLOUR, "s", "--")}


def first_mode_panels(hz_ax: Axes, zeta_ax: Axes, fm: FirstMode | None) -> None:
    """Figure 19: first-mode frequency per half cycle (Hz) and damping ratio per cycle (%).

    x is the time from release of each half cycle / cycle (measured and simulated extrema need
    not pair up one to one, so times line them up where indices would not); the half-cycle
    index is used only when a side gives no usable times.
    """
    hz_ax.set_label("first_mode_hz")
    zeta_ax.set_label("first_mode_damping")
    signal = fm.signal if fm else None
    sig = CHANNEL_TITLES.get(str(signal), str(signal)).lower() if signal else "signal n/a"
    hz_ax.set_title(f"First mode frequency per half cycle ({sig})", fontsize=10, loc="left")
    zeta_ax.set_title(f"First mode damping ratio per cycle ({sig})", fontsize=10, loc="left")
    model_hz = num(fm.model_hz if fm else None)
    series = {side: _series(fm, side) for side in SIDES}
    by_time = all(s["hz_x_is_time"] for s in series.values() if s["hz"].size)
    free_hz: list[float] = []
    free_zeta: list[float] = [0.0]
    hz_series: list[_Series] = []
    zeta_series: list[_Series] = []
    for side, (colour, marker, ls) in SIDES.items():
        s = series[side]
        hz, lash = s["hz"], s["hz_lash"]
        if np.isfinite(hz).any():
            x = s["hz_t"] if by_time else np.arange(1.0, hz.size + 1)
            label = (f"{side} (INVALID)" if _side(fm, side).invalid_reasons else
                     f"{side} (mean {fmt(_side(fm, side).mean_hz, '.3f', ' Hz')})")
            _plot(hz_ax, x, hz, lash, colour, marker, ls, f"hz:{side}", label)
            hz_series.append((x, hz, lash, colour))
            free_hz += [v for v in hz[~lash] if math.isfinite(v)]
        zeta = s["zeta"] * 100.0
        if np.isfinite(zeta).any():
            x = s["zeta_t"] if by_time else np.arange(1.0, zeta.size + 1)
            mean = fmt(_side(fm, side).mean_damping_ratio, ".1f", " %", 100.0)
            _plot(zeta_ax, x, zeta, s["zeta_lash"], colour, marker, ls, f"damping:{side}",
                  f"{side} (INVALID)" if _side(fm, side).invalid_reasons
                  else f"{side} (mean {mean})")
            zeta_series.append((x, zeta, s["zeta_lash"], colour))
            free_zeta += [v for v in zeta[~s["zeta_lash"]] if math.isfinite(v)]
    if not math.isnan(model_hz):
        hz_ax.axhspan(0.95 * model_hz, 1.05 * model_hz, color="0.5", alpha=0.12, linewidth=0,
                      label="model ±5 %")
        hz_ax.axhline(model_hz, color="black", linewidth=0.9, linestyle=":", gid="model_hz",
                      label=f"model modal {model_hz:.3f} Hz")
        free_hz += [0.93 * model_hz, 1.07 * model_hz]
    _limits(hz_ax, free_hz, hz_series, ".2f")
    flags = [f"{side} INVALID: {r}" for side in SIDES for r in _side(fm, side).invalid_reasons]
    if flags:  # a flagged figure is never shown as a plain result: say why, on the panel
        hz_ax.text(0.01, 0.97, "\n".join(textwrap.fill(f, 80) for f in flags),
                   transform=hz_ax.transAxes, va="top", ha="left", fontsize=6.5,
                   color="#b00020", gid="first_mode_invalid",
                   bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "none"})
    _limits(zeta_ax, free_zeta, zeta_series, ".0f")
    lashed = any(s["hz_lash"].any() or s["zeta_lash"].any() for s in series.values())
    xlab = "time from release (s)" if by_time else "half cycle / cycle"
    for ax, what, ylab in ((hz_ax, "half cycles", "frequency (Hz)"),
                           (zeta_ax, "cycles", "damping ratio (%)")):
        grid_on(ax)
        ax.set_ylabel(ylab)
        ax.set_xlabel(xlab)
        if not [ln for ln in ax.get_lines() if str(ln.get_gid()).split(":")[0] in
                ("hz", "damping")]:
            no_data(ax, f"n/a: no {what} found")
        handles, _ = ax.get_legend_handles_labels()
        if lashed:
            handles.append(Line2D([], [], linestyle="none", marker="o", color="0.3",
                                  markerfacecolor="white", label="across a lash passage"))
        if handles:
            ax.legend(handles=handles, fontsize=7.5, loc="lower center", ncol=2,
                      framealpha=0.9, columnspacing=1.2)


def _side(fm: FirstMode | None, side: str) -> CycleFit:
    """The measured or simulated fit; an empty one (all NaN) when missing."""
    fit = getattr(fm, side) if fm else None
    return fit if isinstance(fit, CycleFit) else _NO_FIT


_NO_FIT = CycleFit((), (), (), (), (), (), math.nan, math.nan, math.nan, math.nan, (), ())


def _series(fm: FirstMode | None, side: str) -> dict[str, Any]:
    fit = _side(fm, side)
    hz = values(fit.half_cycle_hz)
    hz_t = values(fit.half_cycle_t_s)
    # lash passages and excluded half cycles (flat wiggles, off the mode's band) drawn hollow
    hz_lash = flags(list(fit.half_cycle_in_lash), hz.size) | flags(
        list(fit.half_cycle_excluded), hz.size)
    zeta = values(fit.cycle_damping_ratio)
    zeta_t = values(fit.cycle_t_s)
    # cycle k spans half cycles k .. k+2 (its decrement compares ranges k and k+2)
    if zeta.size == hz.size - 2:
        zeta_lash = np.array([bool(hz_lash[k:k + 3].any()) for k in range(zeta.size)],
                             dtype=bool)
    else:
        zeta_lash = np.zeros(zeta.size, dtype=bool)
    ok_t = hz_t.size == hz.size and bool(np.isfinite(hz_t).all())
    if not (zeta_t.size == zeta.size and bool(np.isfinite(zeta_t).all())):
        ok_t = ok_t and zeta.size == 0
    return {"hz": hz, "hz_t": hz_t, "hz_lash": hz_lash, "zeta": zeta, "zeta_t": zeta_t,
            "zeta_lash": zeta_lash, "hz_x_is_time": ok_t}


def _plot(ax: Axes, x: FloatArray, y: FloatArray, lash: NDArray[np.bool_], colour: str,
          marker: str, ls: str, gid: str, label: str) -> None:
    """Every point as a marker (``gid``); the line joins only the lash-free neighbours."""
    ax.plot(x, y, color=colour, marker=marker, linestyle="none", markersize=5, gid=gid)
    joined = np.where(lash, np.nan, y)
    ax.plot(x, joined, color=colour, marker=marker, linestyle=ls, linewidth=1.0, markersize=5,
            gid=f"{gid}:line", label=label)
    if lash.any():
        ax.plot(x[lash], y[lash], linestyle="none", marker=marker, markersize=5,
                markerfacecolor="white", markeredgecolor=colour, zorder=4, gid=f"{gid}:lash")


def _limits(ax: Axes, keep: list[float], series: list[_Series], spec: str) -> None:
    """Y range over ``keep`` (lash-free values and references); others marked at the edge."""
    if not keep:
        return
    all_y = np.concatenate([y for _, y, _, _ in series] or [np.zeros(0)])
    all_y = all_y[np.isfinite(all_y)]
    lo, hi = min(keep), max(keep)
    if len(keep) <= 1 and all_y.size:  # nothing lash-free to protect: show everything
        lo, hi = min(lo, float(all_y.min())), max(hi, float(all_y.max()))
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    lo, hi = lo - 0.6 * span, hi + 0.12 * span  # room below for the legend
    ax.set_ylim(lo, hi)
    for x, y, lash, colour in series:
        for xi, yi, in_lash in zip(x, y, lash, strict=True):
            if not math.isfinite(yi) or lo <= yi <= hi:
                continue
            edge = hi if yi > hi else lo
            ax.plot([xi], [edge], linestyle="none", marker="^" if yi > hi else "v",
                    markersize=6, color=colour, clip_on=False, gid="off_scale",
                    markerfacecolor="white" if in_lash else colour)
            if not in_lash:  # a lash passage's value is no estimate of the mode: no number
                ax.annotate(f"{yi:{spec}}", (xi, edge), xytext=(4, -10 if yi > hi else 4),
                            textcoords="offset points", fontsize=7, color=colour)


def metrics_table(ax: Axes, comparison: Comparison | None) -> None:
    """NRMSE per channel and window, axle modes, first-mode means, and the lash crossings."""
    ax.axis("off")
    wins = [w for w in values(comparison.windows_s if comparison else None)
            if not math.isnan(w)] or [1.0, 1.4]
    keys = [_window_key(comparison, w) for w in wins]
    header = ["channel", *[f"NRMSE\n{w:.1f} s" for w in wins], "measured\nHz (ζ)",
              "simulated\nHz (ζ)", "model\nHz"]
    rows = []
    for ch in TWIST_CHANNELS:
        nrmse = _nrmse(comparison, ch)
        am = comparison.axle_mode.get(ch) if comparison else None
        row = [CHANNEL_TITLES.get(ch, ch).replace(" twist", "")]
        row += [fmt(nrmse.get(k), ".1f", " %", 100.0) for k in keys]
        for side in ("measured", "simulated"):
            fit = getattr(am, side) if am else None
            hz = fmt(fit.hz if fit else None, ".2f")
            z = fmt(fit.damping_ratio if fit else None, ".1f", " %", 100.0)
            row.append("n/a" if hz == "n/a" and z == "n/a" else f"{hz} ({z})")
        row.append(fmt(am.model_hz if am else None, ".2f"))
        rows.append(row)
    fm = comparison.first_mode if comparison else None
    row = ["first mode", *["" for _ in keys]]
    for side in ("measured", "simulated"):
        fit = _side(fm, side)
        row.append("INVALID" if fit.invalid_reasons else
                   f"{fmt(fit.mean_hz, '.3f')} "
                   f"({fmt(fit.mean_damping_ratio, '.1f', ' %', 100.0)})")
    row.append(fmt(fm.model_hz if fm else None, ".3f"))
    rows.append(row)
    widths = [0.17, *[0.125 for _ in keys], 0.21, 0.21, 0.11]
    table = ax.table(cellText=rows, colLabels=header, loc="upper center", cellLoc="center",
                     colWidths=widths, bbox=Bbox.from_bounds(0.0, 0.42, 1.0, 0.58))
    table.auto_set_font_size(False)
    table.set_fontsize(8.5)
    for (r, _c), cell in table.get_celld().items():
        cell.set_edgecolor("0.75")
        if r == 0:
            cell.set_facecolor("#e8edf5")
            cell.set_text_props(weight="bold", fontsize=8)
    ax.set_title("NRMSE (of the measured peak-to-peak) and modes", fontsize=10, loc="left")
    ax.text(0.0, 0.37, lash_summary(comparison.lash if comparison else None),
            transform=ax.transAxes,
            va="top", ha="left", fontsize=8.5, family="monospace", linespacing=1.45)



def _nrmse(comparison: Comparison | None, ch: str) -> Mapping[str, float]:
    fit = comparison.channels.get(ch) if comparison else None
    return fit.nrmse if fit else {}


def _window_key(comparison: Comparison | None, w: float) -> str:
    """The NRMSE key of window ``w`` ("1.0", "1.4"), found among the keys present."""
    for ch in TWIST_CHANNELS:
        nrmse = _nrmse(comparison, ch)
        if nrmse:
            for k in nrmse:
                try:
                    if abs(float(k) - w) < 1e-9:
                        return str(k)
                except (TypeError, ValueError):
                    continue
    return f"{w:.1f}"


def lash_summary(lash: LashComparison | None) -> str:
    """Crossing counts, first separation and sidedness, measured against simulated."""
    lines = [f"{'Lash crossings':<18}  {'measured':<14}  simulated"]
    for label, fn in (
        ("parking pawl", lambda s: _count(s, "parking_pawl")),
        ("final drive", lambda s: _count(s, "final_drive")),
        ("first separation", _first_separation),
        ("double-sided", lambda s: _yes_no(s.double_sided if s else None)),
    ):
        lines.append(f"{label:<18}  {fn(lash.measured if lash else None):<14}  "
                     f"{fn(lash.simulated if lash else None)}")
    for side in ("measured", "simulated"):
        passages = getattr(lash, side) if lash else None
        pattern = passages.pattern if passages else None
        if isinstance(pattern, str) and pattern:
            lines.append(f"pattern, {side:<9}  {pattern[:48]}")
    return "\n".join(lines)


def _first_separation(side: LashPassages | None) -> str:
    t = fmt(side.first_separation_t_s if side else None, ".3f", " s")
    if t == "n/a" and side is not None and not side.crossings:
        return "none"
    return t


def _count(side: LashPassages | None, element: str) -> str:
    f = num(side.count.get(element) if side else None)
    if math.isnan(f):
        return "n/a"
    return "none" if f == 0 else f"{int(f)}"


def _yes_no(v: bool | None) -> str:
    return "yes" if v is True else "no" if v is False else "n/a"
