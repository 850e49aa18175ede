"""The Rerun dashboard of a test: measured and simulated twist overlaid, gaps, accelerations.

The only module importing :mod:`rerun`. :func:`write_rrd` turns a finished
:class:`~twin.analysis.testrun.TestRun` into an ``.rrd`` (columns sent with ``send_columns``, the
default
:func:`blueprint` stored in the file); :class:`LiveDashboard` logs the same entities while a test
runs, to a spawned native viewer, a web viewer bound to 127.0.0.1 (:mod:`twin.views.webviewer`)
and/or an ``.rrd`` file.

Entities (``<ch>`` in :data:`~twin.analysis.testrun.TWIST_CHANNELS`, values in SI units: rad, m,
m/s^2)::

    /measured/<ch>  /simulated/<ch>  /residual/<ch>     twist (residual = measured - simulated)
    /measured_mv/<ch>                                   raw bridge output, mV
    /gaps/<clearance>  /gaps/<clearance>/lash_{upper,lower}   x and the flank positions +-lash/2
    /impacts/<clearance>                                closing contacts, marked on the flank
    /events  /events/marks/<ch>                         trigger, release, ... (log + plot marks)
    /accel/measured/<signal>  /accel/simulated/<signal>
    /summary                                            markdown summary of the test

Timelines: ``recorded_time`` (the recording's clock, ``t_ns``) and ``since_release`` (duration
from the release, so a test can be scrubbed relative to the drop; live it starts once the release
is known). Simulated samples are logged only where the model runs (after the release), on the
measured timestamps.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Collection, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.analysis.testrun import ACCEL_SIGNALS, TWIST_CHANNELS, TestRun
from twin.errors import OutputError
from twin.views import webviewer

try:
    import rerun as rr
    import rerun.blueprint as rrb
    from rerun.components import MarkerShape
except ImportError as exc:  # a broken or partial install: say what is missing, not a traceback
    raise OutputError("the Rerun dashboard needs rerun-sdk 0.41 "
                      "(pip install 'rerun-sdk==0.41.0')") from exc

RECORDED_TIMELINE = "recorded_time"
RELEASE_TIMELINE = "since_release"

#: Series colours (RGB), the same in every view: blue measured, orange simulated.
MEASURED_RGB = (30, 160, 255)
SIMULATED_RGB = (255, 130, 0)
RESIDUAL_RGB = (220, 60, 220)
LASH_RGB = (150, 150, 150)
IMPACT_RGB = (255, 50, 50)
EVENT_RGB = (40, 40, 40)
#: The raw-mV view (three measured signals) uses one hue per signal.
SIGNAL_RGB = ((60, 200, 120), (240, 210, 40), (170, 120, 255))

CHANNEL_TITLES = {"axle_left": "Left axle", "axle_right": "Right axle",
                  "output_shaft": "Output shaft"}
ACCEL_TITLES = {"bar_left_m_per_s2": "Left bar accel", "bar_right_m_per_s2": "Right bar accel",
                "pinion_tangential_m_per_s2": "Pinion tangential accel"}
CLEARANCE_TITLES = {"parking_pawl": "Parking pawl", "final_drive": "Final drive"}
_MARKED_EVENTS = ("trigger", "release")

FloatArray = NDArray[np.float64]


class DashboardError(OutputError):
    """Bad input to the dashboard, a recording it cannot write or a viewer that cannot be
    started (an output error: the dashboard is an output of the twin)."""


def _title(name: str, titles: Mapping[str, str]) -> str:
    return titles.get(name, name.replace("_", " ").capitalize())


def blueprint(*, timeline: str = RELEASE_TIMELINE,
              clearances: tuple[str, ...] = ("parking_pawl", "final_drive"),
              play_state: Literal["paused", "following", "playing"] = "paused") -> rrb.Blueprint:
    """The default layout: three twist views on the left, gaps, signals and summary on the right.

    Each twist view overlays measured and simulated (a second tab holds the residual); the
    right column has one gap view per clearance with its lash band and impacts, a tab per
    accelerometer (measured and simulated overlaid) and one with the raw mV, and the summary
    beside the event log. ``timeline`` is shown first; ``play_state`` "following" suits live.
    """
    twist = []
    for ch in TWIST_CHANNELS:
        title = _title(ch, CHANNEL_TITLES)
        twist.append(rrb.Tabs(
            rrb.TimeSeriesView(
                name=f"{title} twist (rad)", origin="/",
                contents=[f"/measured/{ch}", f"/simulated/{ch}", f"/events/marks/{ch}"],
                plot_legend=rrb.PlotLegend(corner="RightTop"),
            ),
            rrb.TimeSeriesView(name=f"{title} residual (rad)", origin="/",
                               contents=[f"/residual/{ch}"]),
            active_tab=0,
        ))
    gaps = [
        rrb.TimeSeriesView(
            name=f"{_title(c, CLEARANCE_TITLES)} gap x (m), lash band",
            origin="/", contents=[f"/gaps/{c}/**", f"/impacts/{c}"],
            plot_legend=rrb.PlotLegend(visible=False),  # small view; the title names the lines
        )
        for c in clearances
    ]
    accel = [
        rrb.TimeSeriesView(name=f"{_title(sig, ACCEL_TITLES)} (m/s²)", origin="/",
                           contents=[f"/accel/measured/{sig}", f"/accel/simulated/{sig}"])
        for sig in ACCEL_SIGNALS
    ]
    signals = rrb.Tabs(*accel, rrb.TimeSeriesView(name="Bridges (mV)", origin="/measured_mv"))
    text = rrb.Tabs(rrb.TextDocumentView(name="Summary", origin="/summary"),
                    rrb.TextLogView(name="Events", origin="/events"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*twist),
            rrb.Vertical(rrb.Vertical(*gaps), signals, text, row_shares=[2.4, 1.3, 1.3]),
            column_shares=[3.0, 2.0],
        ),
        rrb.TimePanel(timeline=timeline, state="collapsed", play_state=play_state),
        collapse_panels=True,
    )


def _f64(values: ArrayLike, n: int, what: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (n,):
        raise DashboardError(f"{what}: shape {arr.shape}, expected ({n},) like its t_ns")
    return arr


def _i64(t_ns: ArrayLike, what: str) -> NDArray[np.int64]:
    arr = np.asarray(t_ns)
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise DashboardError(f"{what}: t_ns must be a 1-D integer array (ns), got "
                             f"{arr.dtype} {arr.shape}")
    return arr.astype(np.int64)


class _Logger:
    """Writes the dashboard entities to one recording stream (shared by file and live)."""

    def __init__(self, rec: rr.RecordingStream, release_t_ns: int | None) -> None:
        self.rec = rec
        self.release_t_ns = release_t_ns
        self._styled: set[str] = set()
        self._t_cache: tuple[NDArray[np.int64], list[rr.TimeColumn]] | None = None

    def _times(self, t_ns: NDArray[np.int64]) -> list[rr.TimeColumn]:
        cols = [rr.TimeColumn(RECORDED_TIMELINE, timestamp=t_ns.astype("datetime64[ns]"))]
        if self.release_t_ns is not None:
            rel = (t_ns - self.release_t_ns).astype("timedelta64[ns]")
            cols.append(rr.TimeColumn(RELEASE_TIMELINE, duration=rel))
        return cols

    def _set_time(self, t_ns: int) -> None:
        self.rec.set_time(RECORDED_TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"))
        if self.release_t_ns is not None:
            self.rec.set_time(RELEASE_TIMELINE,
                              duration=np.timedelta64(int(t_ns) - self.release_t_ns, "ns"))

    def forget_times(self) -> None:
        self._t_cache = None

    def _send(self, entity: str, t_ns: NDArray[np.int64], values: FloatArray) -> None:
        keep = np.isfinite(values)
        if keep.all():
            # The entities of one call share their t_ns array: build its columns once.
            if self._t_cache is None or self._t_cache[0] is not t_ns:
                self._t_cache = (t_ns, self._times(t_ns))
            times = self._t_cache[1]
        elif keep.any():
            times = self._times(t_ns[keep])
        else:
            return
        self.rec.send_columns(entity, indexes=times,
                              columns=rr.Scalars.columns(scalars=values[keep]))

    def line(self, entity: str, t_ns: NDArray[np.int64], values: FloatArray,
             name: str, rgb: tuple[int, int, int], width: float = 1.5) -> None:
        """Send the finite samples of one series as columns (style logged once, static)."""
        if entity not in self._styled:
            self.rec.log(entity, rr.SeriesLines(colors=[rgb], names=[name], widths=[width]),
                         static=True)
            self._styled.add(entity)
        self._send(entity, t_ns, values)

    def points(self, entity: str, t_ns: NDArray[np.int64], values: FloatArray, name: str,
               rgb: tuple[int, int, int], marker: MarkerShape = MarkerShape.Cross,
               size: float = 6.0) -> None:
        if entity not in self._styled:
            self.rec.log(entity, rr.SeriesPoints(colors=[rgb], names=[name], markers=[marker],
                                                 marker_sizes=[size]), static=True)
            self._styled.add(entity)
        self._send(entity, t_ns, values)

    def twist(self, kind: str, t_ns: NDArray[np.int64], values: Mapping[str, ArrayLike],
              rgb: tuple[int, int, int]) -> None:
        for ch, v in values.items():
            self.line(f"/{kind}/{ch}", t_ns, _f64(v, t_ns.size, f"{kind} {ch}"),
                      f"{kind} {ch}", rgb)

    def measured_mv(self, t_ns: NDArray[np.int64], values: Mapping[str, ArrayLike]) -> None:
        for i, (ch, v) in enumerate(values.items()):
            self.line(f"/measured_mv/{ch}", t_ns, _f64(v, t_ns.size, f"measured_mv {ch}"),
                      f"{ch} (mV)", SIGNAL_RGB[i % len(SIGNAL_RGB)])

    def residual(self, t_ns: NDArray[np.int64], measured: Mapping[str, ArrayLike],
                 simulated: Mapping[str, ArrayLike]) -> None:
        for ch in simulated:
            if ch not in measured:
                continue
            r = (_f64(measured[ch], t_ns.size, f"measured {ch}")
                 - _f64(simulated[ch], t_ns.size, f"simulated {ch}"))
            self.line(f"/residual/{ch}", t_ns, r, f"residual {ch}", RESIDUAL_RGB)

    def gaps(self, t_ns: NDArray[np.int64], gaps_m: Mapping[str, ArrayLike]) -> None:
        for c, v in gaps_m.items():
            self.line(f"/gaps/{c}", t_ns, _f64(v, t_ns.size, f"gap {c}"), f"{c} x",
                      SIMULATED_RGB)

    def lash_band(self, clearance: str, lash_m: float, t0_ns: int, t1_ns: int) -> None:
        """Flank positions +-lash/2 as two constant lines over [t0, t1]."""
        t = np.array([t0_ns, t1_ns], dtype=np.int64)
        for side, sign in (("upper", 1.0), ("lower", -1.0)):
            self.line(f"/gaps/{clearance}/lash_{side}", t, np.full(2, sign * lash_m / 2.0),
                      f"flank {'+' if sign > 0 else '-'}lash/2", LASH_RGB, width=1.0)

    def accel(self, t_ns: NDArray[np.int64], values: Mapping[str, ArrayLike],
              kind: str) -> None:
        rgb = SIMULATED_RGB if kind == "simulated" else MEASURED_RGB
        for sig, v in values.items():
            self.line(f"/accel/{kind}/{sig}", t_ns, _f64(v, t_ns.size, f"accel {sig}"),
                      f"{kind} {sig}", rgb)

    def event(self, t_ns: int, kind: str, detail: str) -> None:
        self._set_time(t_ns)
        text = f"{kind}: {detail}" if detail else kind
        self.rec.log("/events", rr.TextLog(text, level="INFO"))

    def impacts(self, t_ns: NDArray[np.int64], elements: list[str], sides: FloatArray,
                lash_m: Mapping[str, float]) -> None:
        for c in dict.fromkeys(elements):
            sel = np.array([e == c for e in elements])
            flank = sides[sel] * lash_m.get(c, math.nan) / 2.0
            self.points(f"/impacts/{c}", t_ns[sel], flank, f"{c} impact", IMPACT_RGB)

    def summary(self, text: str) -> None:
        self.rec.log("/summary", rr.TextDocument(text, media_type="text/markdown"), static=True)


def _fmt(x: Any, spec: str = ".4g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, (int, float)):
        return format(x, spec)
    return str(x)


def summary_markdown(run: TestRun) -> str:
    """Markdown text of ``run.summary()``: test, set-up, calibration and the key metrics."""
    s = run.summary()
    setup: dict[str, Any] = s.get("setup") or {}
    comp = run.comparison
    out = [f"# Test {s['test_id']} — {s['experiment']}", "",
           f"- source: `{s['source']}`", f"- model: `{s['model']}`",
           f"- samples: {s['samples']}"]
    masses = setup.get("masses_kg") or [setup.get("mass_left_kg"), setup.get("mass_right_kg")]
    if any(m is not None for m in masses):
        out.append(f"- masses: left {_fmt(masses[0])} kg, right {_fmt(masses[-1])} kg")
    release = setup.get("release")
    if isinstance(release, dict) and release.get("method"):
        unc = release.get("uncertainty_ms")
        out.append(f"- release instant: {release['method']}"
                   + (f" (±{_fmt(unc, '.2f')} ms)" if unc is not None else ""))
    for key in ("arm_length_m", "mean_load_torque_nm", "solver"):
        if key in setup:
            out.append(f"- {key}: {_fmt(setup[key])}")
    cal = s.get("calibration") or {}
    cal_rows = cal.get("channels", cal) if isinstance(cal, dict) else {}
    info = cal.get("info") if isinstance(cal, dict) else None
    if isinstance(cal, dict) and cal.get("source"):
        dep = isinstance(info, dict) and info.get("model_dependent")
        out.append(f"- calibration: {cal['source']}"
                   + (" — **model-dependent** (load-step gains divide by the twin's own "
                      "static twist)" if dep else ""))
    if isinstance(cal_rows, dict) and cal_rows:
        out += ["", "## Calibration", "", "| channel | offset (mV) | gain (mV/rad) | source |",
                "|---|---|---|---|"]
        for ch, c in cal_rows.items():
            if isinstance(c, dict):
                out.append(f"| {ch} | {_fmt(c.get('offset_mv'))} | "
                           f"{_fmt(c.get('gain_mv_per_rad'))} | {c.get('source', '')} |")
    # the JSON summary's key for a window (metrics' "1.0"), as the NRMSE mappings hold it
    windows = [f"{w:.1f}" for w in comp.windows_s] if comp else []
    if comp and comp.channels:
        out += ["", "## NRMSE", "", "| channel | " + " | ".join(f"{w} s" for w in windows) + " |",
                "|---|" + "---|" * len(windows)]
        for ch, m in comp.channels.items():
            out.append(f"| {ch} | " + " | ".join(_fmt(m.nrmse.get(w), ".3f") for w in windows)
                       + " |")
    fm = comp.first_mode if comp else None
    if fm:
        out += ["", f"## First mode ({fm.signal})", "", f"- model: {_fmt(fm.model_hz)} Hz"]
        for side, fit in (("measured", fm.measured), ("simulated", fm.simulated)):
            if fit and fit.invalid_reasons:  # flagged, never a plain result
                out.append(f"- {side}: **INVALID**: " + "; ".join(fit.invalid_reasons))
                continue
            out.append(f"- {side}: {_fmt(fit.mean_hz if fit else None)} Hz, damping ratio "
                       f"{_fmt(fit.mean_damping_ratio if fit else None, '.3f')}")
    if comp and comp.axle_mode:
        out += ["", "## Axle modes", "", "| channel | model (Hz) | measured (Hz, ζ) | "
                "simulated (Hz, ζ) |", "|---|---|---|---|"]
        for ch, d in comp.axle_mode.items():
            me, si = d.measured, d.simulated
            out.append(f"| {ch} | {_fmt(d.model_hz)} | {_fmt(me.hz if me else None)}, "
                       f"{_fmt(me.damping_ratio if me else None, '.3f')} | "
                       f"{_fmt(si.hz if si else None)}, "
                       f"{_fmt(si.damping_ratio if si else None, '.3f')} |")
    if comp and comp.lash:
        out += ["", "## Lash crossings", ""]
        for side, p in (("measured", comp.lash.measured), ("simulated", comp.lash.simulated)):
            counts = ", ".join(f"{k} {v}" for k, v in (p.count if p else {}).items())
            out.append(f"- {side}: {counts or 'none'}; first separation "
                       f"{_fmt(p.first_separation_t_s if p else None, '.4f')} s; double-sided "
                       f"{p.double_sided if p else 'n/a'}")
            if p and any(p.durations_s.values()):
                out.append(f"  - {side} flat stretches (ms): " + "; ".join(
                    f"{k} " + ", ".join(f"{1e3 * d:.0f}" for d in v)
                    for k, v in p.durations_s.items() if v))
    imps = s.get("simulated_impacts") or []
    out += ["", f"Simulated impacts: {len(imps)}"]
    return "\n".join(out) + "\n"


def write_rrd(path: str | Path, run: TestRun, *, application_id: str = "rigtwin") -> Path:
    """Write ``run`` as a Rerun recording with the default blueprint; returns the path.

    Raises
    ------
    DashboardError
        When the file cannot be written or an array does not match its timestamps.
    """
    out = Path(path)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DashboardError(f"{out}: cannot create the folder: {exc}") from exc
    t_ns = _i64(run.t_ns, "run.t_ns")
    rec = rr.RecordingStream(application_id, recording_id=f"{run.test_id}-{os.getpid()}-{id(run)}")
    try:
        rec.save(out, default_blueprint=blueprint(clearances=tuple(run.gaps_m) or
                                                   ("parking_pawl", "final_drive")))
    except Exception as exc:  # rerun raises plain exceptions for unwritable paths
        raise DashboardError(f"{out}: cannot write the Rerun recording: {exc}") from exc
    rr.set_log_time_enabled(False, recording=rec)  # wall-clock of the replay means nothing here
    log = _Logger(rec, run.release_t_ns)
    try:
        log.twist("measured", t_ns, run.measured_rad, MEASURED_RGB)
        log.twist("simulated", t_ns, run.simulated_rad, SIMULATED_RGB)
        log.residual(t_ns, run.measured_rad, run.simulated_rad)
        log.measured_mv(t_ns, run.measured_mv)
        log.gaps(t_ns, run.gaps_m)
        if t_ns.size:
            for c, lash in run.lash_m.items():
                log.lash_band(c, lash, int(t_ns[0]), int(t_ns[-1]))
        acc_t = _i64(run.accel_t_ns, "run.accel_t_ns")
        log.accel(acc_t, run.accel_measured, "measured")
        log.accel(acc_t, run.accel_simulated, "simulated")
        if run.impacts:
            log.impacts(np.array([i.t_ns for i in run.impacts], dtype=np.int64),
                        [i.element for i in run.impacts],
                        np.array([float(i.side) for i in run.impacts]), run.lash_m)
        for e in sorted(run.events, key=lambda e: e.t_ns):
            log.event(e.t_ns, e.kind, e.detail)
        _event_marks(log, t_ns, run.measured_rad,
                     [(e.t_ns, e.kind) for e in run.events if e.kind in _MARKED_EVENTS])
        log.summary(summary_markdown(run))
        rec.flush()
    finally:
        rec.disconnect()
    return out


def _event_marks(log: _Logger, t_ns: NDArray[np.int64], measured: Mapping[str, ArrayLike],
                 events: list[tuple[int, str]]) -> None:
    """Diamonds on the measured curves at the trigger/release instants (value interpolated)."""
    if not events or not t_ns.size:
        return
    ev_t = np.array(sorted(t for t, _ in events), dtype=np.int64)
    x = (t_ns - t_ns[0]).astype(np.float64)
    for ch, v in measured.items():
        vals = np.interp((ev_t - t_ns[0]).astype(np.float64), x, np.asarray(v, dtype=np.float64))
        log.points(f"/events/marks/{ch}", ev_t, vals, "trigger / release", EVENT_RGB,
                   marker=MarkerShape.Diamond, size=7.0)


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class LiveDashboard:
    """Log a running test to a viewer and/or an ``.rrd`` file; a context manager.

    Parameters
    ----------
    rrd_path : also (or only) stream everything to this ``.rrd`` file
    web : serve the web viewer on 127.0.0.1 (see :attr:`url`) when no native viewer is spawned
    spawn : start a native viewer; ``None`` = where a display exists (DISPLAY/WAYLAND_DISPLAY)
    application_id : Rerun application id (the blueprint is stored per application)
    flush_interval_s : arrays are queued and sent at most this often (0: on every call)

    Arrays go out as one column batch per entity and flush (a per-sample ``log`` costs ~40 µs
    per entity, too much at 2 kHz on a 2-core rig PC; and a viewer fed 700 tiny chunks/s falls
    behind where one fed 10 larger ones per entity keeps up). Instants (events, impacts,
    summary) are sent at once with ``set_time`` + ``log``. The ``since_release`` timeline
    starts at the first release event.
    """

    def __init__(self, *, rrd_path: str | Path | None = None, web: bool = False,
                 spawn: bool | None = None, application_id: str = "rigtwin",
                 flush_interval_s: float = 0.1) -> None:
        self._closed = False
        self._viewer: webviewer.ViewerProcess | None = None
        self.url: str | None = None
        self.rrd_path = Path(rrd_path) if rrd_path is not None else None
        self.flush_interval_s = flush_interval_s
        self._rec = rr.RecordingStream(application_id)
        self._log = _Logger(self._rec, None)
        self._lash_m: dict[str, float] = {}
        self._band_t_ns: int | None = None  # last time the lash band was extended to
        self._sim_end_t_ns: int | None = None
        self._pending: dict[str, list[tuple[NDArray[np.int64], dict[str, FloatArray]]]] = {}
        self._last_flush = time.monotonic()
        sinks: list[Any] = []
        do_spawn = _has_display() if spawn is None else spawn
        try:
            if do_spawn:
                self._viewer = webviewer.start_native_viewer()
                sinks.append(rr.GrpcSink(self._viewer.grpc_url))
            elif web:
                self._viewer = webviewer.start_live_web_viewer()
                sinks.append(rr.GrpcSink(self._viewer.grpc_url))
                self.url = self._viewer.url
            if self.rrd_path is not None:
                self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
                sinks.append(rr.FileSink(str(self.rrd_path)))
            if sinks:
                self._rec.set_sinks(*sinks, default_blueprint=blueprint(timeline=RECORDED_TIMELINE,
                                                                  play_state="following"))
        except webviewer.ViewerError as exc:
            self.close()
            raise DashboardError(str(exc)) from exc
        except Exception as exc:
            self.close()
            raise DashboardError(f"cannot open the live dashboard sinks: {exc}") from exc

    def __enter__(self) -> LiveDashboard:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _t(self, t_ns: ArrayLike) -> NDArray[np.int64]:
        if self._closed:
            raise DashboardError("live dashboard is closed")
        return _i64(t_ns, "live t_ns")

    def _queue(self, kind: str, t: NDArray[np.int64], values: Mapping[str, ArrayLike]) -> None:
        # Copies: the caller may refill its buffers before the flush.
        vals = {k: _f64(v, t.size, f"{kind} {k}").copy() for k, v in values.items()}
        if vals and t.size:
            self._pending.setdefault(kind, []).append((t.copy(), vals))

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self, kinds: Collection[str] | None = None) -> None:
        """Send the queued arrays now; only those of ``kinds`` when given (of "measured",
        "measured_mv", "simulated", "residual", "gaps", "accel"), the others stay queued."""
        if kinds is None:
            pending, self._pending = self._pending, {}
        else:
            pending = {k: self._pending.pop(k) for k in kinds if k in self._pending}
        self._last_flush = time.monotonic()
        for kind, entries in pending.items():
            groups: list[list[tuple[NDArray[np.int64], dict[str, FloatArray]]]] = []
            for e in entries:  # consecutive calls with the same channels become one batch
                if groups and groups[-1][0][1].keys() == e[1].keys():
                    groups[-1].append(e)
                else:
                    groups.append([e])
            for g in groups:
                t = np.concatenate([e[0] for e in g])
                vals = {k: np.concatenate([e[1][k] for e in g]) for k in g[0][1]}
                self._log.forget_times()
                self._emit(kind, t, vals)

    def _emit(self, kind: str, t: NDArray[np.int64], vals: dict[str, FloatArray]) -> None:
        if kind == "measured_mv":
            self._log.measured_mv(t, vals)
        elif kind == "gaps":
            self._log.gaps(t, vals)
            live = np.zeros(t.size, dtype=bool)
            for g in vals.values():
                live |= np.isfinite(g)
            self._extend_band(t[live])
        elif kind == "accel":
            self._log.accel(t, vals, "measured")
        else:
            rgb = {"measured": MEASURED_RGB, "simulated": SIMULATED_RGB}.get(kind, RESIDUAL_RGB)
            self._log.twist(kind, t, vals, rgb)

    def _extend_band(self, t: NDArray[np.int64], force: bool = False) -> None:
        # One band point per second keeps the lines growing at negligible cost.
        if not self._lash_m or not t.size:
            return
        end = int(t[-1])
        self._sim_end_t_ns = end
        if self._band_t_ns is None:
            self._band_t_ns = int(t[0])
        if (force and end > self._band_t_ns) or end - self._band_t_ns >= 1_000_000_000:
            for c, lash in self._lash_m.items():
                self._log.lash_band(c, lash, self._band_t_ns, end)
            self._band_t_ns = end

    def log_measured(self, t_ns: ArrayLike, measured_rad: Mapping[str, ArrayLike],
                     measured_mv: Mapping[str, ArrayLike]) -> None:
        """Measured twist (rad) and raw bridge output (mV), arrays (k,) on ``t_ns`` (k,)."""
        t = self._t(t_ns)
        self._queue("measured", t, measured_rad)
        self._queue("measured_mv", t, measured_mv)
        self._maybe_flush()

    def log_simulated(self, t_ns: ArrayLike, simulated_rad: Mapping[str, ArrayLike],
                      gaps_m: Mapping[str, ArrayLike],
                      measured_rad: Mapping[str, ArrayLike] | None = None) -> None:
        """Simulated twist and gaps (k,) on ``t_ns`` (k,); residual when measured is given."""
        t = self._t(t_ns)
        self._queue("simulated", t, simulated_rad)
        self._queue("gaps", t, gaps_m)
        if measured_rad is not None:
            n = t.size
            self._queue("residual", t, {
                ch: _f64(measured_rad[ch], n, f"measured {ch}")
                - _f64(simulated_rad[ch], n, f"simulated {ch}")
                for ch in simulated_rad if ch in measured_rad})
        self._maybe_flush()

    def log_accel(self, t_ns: ArrayLike, values: Mapping[str, ArrayLike]) -> None:
        """Measured accelerometer signals (m/s^2), arrays (k,) on ``t_ns`` (k,)."""
        self._queue("accel", self._t(t_ns), values)
        self._maybe_flush()

    def set_lash(self, lash_m: Mapping[str, float]) -> None:
        """Clearance widths: draws the lash band and places impact markers on the flanks."""
        self._lash_m.update(lash_m)

    def log_event(self, t_ns: int, kind: str, detail: str = "") -> None:
        """A time mark (trigger, release, ...); the first release starts ``since_release``."""
        self._t(np.array([t_ns], dtype=np.int64))
        if kind == "release" and self._log.release_t_ns is None:
            self.flush()  # what came before stays on the recorded timeline only
            self._log.release_t_ns = int(t_ns)
        self._log.event(int(t_ns), kind, detail)

    def log_impact(self, t_ns: int, element: str, side: int,
                   rel_velocity_m_per_s: float) -> None:
        """A simulated impact, marked on the flank it closes (+-lash/2 when the lash is set)."""
        t = self._t(np.array([t_ns], dtype=np.int64))
        lash = self._lash_m.get(element, 0.0)
        self._log.forget_times()
        self._log.impacts(t, [element], np.array([float(side)]), {element: lash})
        self._log.event(int(t_ns), "impact",
                        f"{element} side {side:+d}, {rel_velocity_m_per_s:.3g} m/s")

    def log_summary(self, text: str) -> None:
        """Replace the summary panel's markdown."""
        self._t(np.zeros(0, dtype=np.int64))
        self._log.summary(text)

    def close(self) -> None:
        """Flush and disconnect; a web viewer server stops, a native viewer stays open.

        Safe to call twice.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
            if self._sim_end_t_ns is not None:
                self._extend_band(np.array([self._sim_end_t_ns], dtype=np.int64), force=True)
            self._rec.flush(timeout_sec=10.0)
        except Exception:  # closing must not fail on a viewer that went away
            pass
        finally:
            self._rec.disconnect()
            if self._viewer is not None:
                if self.url is None:
                    self._viewer.detach()  # the user's window, not ours to close
                else:
                    self._viewer.close()
