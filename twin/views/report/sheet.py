"""PNG test report: one sheet per test, measured against the twin (the paper's figures 18-21).

:func:`write_report` draws a :class:`~twin.analysis.testrun.TestRun` on one A3-landscape page:

* a title block: test, experiment, masses, arm, source recording, model and the sensor
  calibration (gains, offsets and where they came from);
* measured and simulated twist of the left axle, right axle and output shaft in mrad against
  time from release, the residual faint behind them, over the record and zoomed on the first
  0.6 s where the clunk happens; measured lash crossings marked on the measured traces;
* the relative displacement across the parking pawl and the final drive with the lash band
  shaded, simulated impacts marked on the flanks and measured crossings as ticks;
* first-mode frequency per half cycle and damping ratio per cycle, measured and simulated,
  against the model's modal frequency (figure 19);
* a table of NRMSE per channel and the axle modes, and the lash crossings in numbers.

Every metric may be missing, None or NaN (no crossings in experiment I, a channel without
data): the sheet then says ``n/a`` / ``none`` and still renders. Only the object-oriented
matplotlib API is used (no pyplot), so nothing leaks into global figure state. The panels are
drawn by :mod:`twin.views.report.panels` (time histories) and :mod:`twin.views.report.modes`
(modal).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from twin.analysis.comparison import Crossing
from twin.analysis.testrun import TWIST_CHANNELS, TestRun
from twin.errors import OutputError
from twin.views.report.modes import first_mode_panels, metrics_table
from twin.views.report.panels import (
    CLEARANCES,
    FloatArray,
    channel,
    crossing_handles,
    crossings_of,
    event_marks,
    fit_y_to_window,
    fmt,
    gap_panel,
    get,
    twist_panel,
)

#: A3 landscape (about 420 x 297 mm) at 150 dpi: 2475 x 1752 pixels.
PAGE_SIZE_IN: tuple[float, float] = (16.5, 11.68)
DPI = 150
PAGE_PX: tuple[int, int] = (2475, 1752)
#: Zoom window on the first part of the response, where the lash is crossed (s from release).
ZOOM_S: tuple[float, float] = (-0.05, 0.6)
#: Time shown before the simulation starts (the static pre-load; a longer lead-in is dead).
LEAD_IN_S = 0.25


class _Panel(Protocol):
    """twist_panel and gap_panel: one time-series panel of a named channel or clearance."""

    def __call__(self, ax: Axes, run: TestRun, name: str, t_s: FloatArray,
                 crossings: list[Crossing], /, *, zoom: bool) -> None: ...


EXPERIMENT_TITLES = {
    "mass-release-1": "Experiment I: mass release, no clunk",
    "mass-release-2": "Experiment II: mass release with clunk",
    "rocking": "Experiment III: rocking, then free",
}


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
        raise OutputError(f"cannot write report {out}: {exc}") from exc
    return out


def build_figure(run: TestRun) -> Figure:
    """The report as a matplotlib Figure (not saved); artists carry ``gid`` tags for tests.

    Tags: axes labels ``twist:<ch>``, ``zoom:<ch>``, ``gap:<clearance>``, ``zoomgap:<clearance>``,
    ``first_mode_hz``, ``first_mode_damping``; lines ``measured:<ch>``, ``simulated:<ch>``,
    ``residual:<ch>``, ``crossings:<ch>``, ``gap:<clearance>``, ``impacts:<clearance>``,
    ``measured_crossings:<clearance>``, ``hz:measured|simulated``, ``damping:measured|simulated``
    (``...:lash`` the points across a lash passage), ``model_hz``; patches
    ``lash_band:<clearance>``.
    """
    fig = Figure(figsize=PAGE_SIZE_IN, dpi=DPI, layout=None)
    fig.patch.set_facecolor("white")
    grid = fig.add_gridspec(
        5, 3, left=0.05, right=0.985, bottom=0.05, top=0.78, hspace=0.32, wspace=0.16,
        width_ratios=[2.2, 0.95, 1.4], height_ratios=[1, 1, 1, 0.72, 0.72],
    )
    t_s = _time_s(run)
    comparison = run.comparison
    crossings = crossings_of(comparison.lash if comparison else None)

    full_axes: list[Axes] = []
    zoom_axes: list[Axes] = []
    # one row per twist channel, then per clearance: the full test left, its first 0.6 s right
    rows: list[tuple[_Panel, str, str, str]] = [
        (twist_panel, ch, f"twist:{ch}", f"zoom:{ch}") for ch in TWIST_CHANNELS]
    rows += [(gap_panel, name, f"gap:{name}", f"zoomgap:{name}") for name in CLEARANCES]
    for row, (panel, name, label, zoom_label) in enumerate(rows):
        ax = fig.add_subplot(grid[row, 0], sharex=full_axes[0] if full_axes else None)
        zx = fig.add_subplot(grid[row, 1], sharex=zoom_axes[0] if zoom_axes else None)
        ax.set_label(label)
        zx.set_label(zoom_label)
        for a, zoom in ((ax, False), (zx, True)):
            panel(a, run, name, t_s, crossings, zoom=zoom)
        full_axes.append(ax)
        zoom_axes.append(zx)

    for axes in (full_axes, zoom_axes):
        for a in axes[:-1]:
            a.tick_params(labelbottom=False)
        for a in axes:
            event_marks(a, run)
    full_axes[-1].set_xlabel("time from release (s)")
    zoom_axes[-1].set_xlabel("time from release (s), first 0.6 s")
    _x_limits(full_axes[0], run, t_s)
    zoom_axes[0].set_xlim(*ZOOM_S)
    for a in zoom_axes:
        fit_y_to_window(a, *ZOOM_S)
    handles, _ = full_axes[0].get_legend_handles_labels()
    handles += crossing_handles(crossings)
    # one legend for both twist columns, above them
    full_axes[0].legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0),
                        fontsize=8.5, ncol=max(1, (len(handles) + 1) // 2), frameon=False,
                        borderaxespad=0.2, handlelength=2.2, columnspacing=1.4)

    sub = grid[0:5, 2].subgridspec(4, 1, hspace=0.5, height_ratios=[1.0, 1.0, 0.05, 1.45])
    hz_ax = fig.add_subplot(sub[0])
    zeta_ax = fig.add_subplot(sub[1], sharex=hz_ax)
    table_ax = fig.add_subplot(sub[3])
    first_mode_panels(hz_ax, zeta_ax, comparison.first_mode if comparison else None)
    metrics_table(table_ax, comparison)
    _title_block(fig, run)
    return fig


def _time_s(run: TestRun) -> FloatArray:
    try:
        return np.asarray(run.t_s, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return np.zeros(0)


def _x_limits(ax: Axes, run: TestRun, t_s: FloatArray) -> None:
    """The record from shortly before the simulation starts (all of it when it starts early)."""
    ok = np.isfinite(t_s)
    if ok.sum() < 2 or not t_s[ok].max() > t_s[ok].min():
        ax.set_xlim(ZOOM_S[0], 3.0)
        return
    starts = []
    for ch in TWIST_CHANNELS:
        sim = channel(run.simulated_rad, ch, t_s.size)
        if sim is not None:
            starts.append(float(t_s[np.flatnonzero(np.isfinite(sim) & ok)[0]]))
    t0 = float(t_s[ok].min())
    if starts:
        t0 = max(t0, min(min(starts), 0.0) - LEAD_IN_S)
    ax.set_xlim(t0, float(t_s[ok].max()))


# --- title block -----------------------------------------------------------------------------

def _title_block(fig: Figure, run: TestRun) -> None:
    exp = EXPERIMENT_TITLES.get(run.experiment, run.experiment or "unknown experiment")
    fig.text(0.045, 0.965, f"Test {run.test_id or 'n/a'}  –  {exp}", fontsize=17,
             weight="bold", va="top")
    fig.text(0.045, 0.928, "Driveline clunk rig: measured strain (calibrated to twist) against "
             "the digital twin, time from release", fontsize=10.5, color="0.3", va="top")
    setup = run.setup if isinstance(run.setup, Mapping) else {}
    masses = _masses(setup)
    arm = fmt(setup.get("arm_length_m"), ".2f", " m")
    tm = fmt(setup.get("mean_load_torque_nm"), ".1f", " N m")
    solver = setup.get("solver")
    t = _time_s(run)
    rate = _rate_hz(t)
    trig = ("n/a" if run.trigger_t_ns is None
            else f"{(run.trigger_t_ns - run.release_t_ns) * 1e-6:+.1f} ms")
    release = get(setup, "release", "method")
    unc = get(setup, "release", "uncertainty_ms")
    if release and isinstance(unc, int | float):
        release = f"{release} (±{unc:.2f} ms)"
    modes = get(setup, "model_modes_hz")
    left = [
        f"masses L / R: {masses}    arm: {arm}    mean load T_M: {tm}",
        f"model: {run.model}" + (f" (solver {solver})" if solver else "")
        + f"    first mode {fmt(setup.get('model_first_mode_hz'), '.3f', ' Hz')}"
        f" (ζ {fmt(setup.get('model_first_mode_damping_ratio'), '.1f', ' %', 100.0)})"
        f"    axle modes {fmt(get(modes, 'axle left'), '.2f')} / "
        f"{fmt(get(modes, 'axle right'), '.2f')} Hz",
        f"source: {_short(run.source, 70)}",
        f"samples: {t.size} at {rate}    record {_span(t)}",
        f"release from: {release or 'n/a'}    trigger vs release: {trig}",
    ]
    fig.text(0.045, 0.908, "\n".join(left), fontsize=9.5, va="top", linespacing=1.4,
             family="monospace")
    fig.text(0.55, 0.965, _calibration_text(run.calibration), fontsize=8.5, va="top",
             family="monospace", linespacing=1.4)


def _masses(setup: Mapping[str, Any]) -> str:
    pair = setup.get("masses_kg")
    if isinstance(pair, Sequence) and not isinstance(pair, str) and len(pair) == 2:
        ml, mr = pair[0], pair[1]
    else:
        ml, mr = setup.get("mass_left_kg"), setup.get("mass_right_kg")
    return f"{fmt(ml, '.1f')} / {fmt(mr, '.1f')} kg"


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
    lines = ["Calibration, strain bridge -> twist",
             f"  sensor map: {_short(str(src), 72) if src else 'n/a'}"]
    info = cal.get("info") if isinstance(cal, Mapping) else None
    if isinstance(info, Mapping) and info.get("model_dependent"):
        lines.append("  MODEL-DEPENDENT: load-step gains divide by the twin's static twist")
    if not entries:
        return "\n".join([*lines, "  n/a: no calibration recorded"])
    lines.append(f"  {'channel':<13}{'signal':<17}{'gain mV/rad':>12}{'offset mV':>11}  source")
    for ch, e in entries:
        lines.append(
            f"  {ch:<13}{_short(str(e.get('signal', 'n/a')), 16):<17}"
            f"{fmt(e.get('gain_mv_per_rad'), '.4g'):>12}{fmt(e.get('offset_mv'), '.4g'):>11}"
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
