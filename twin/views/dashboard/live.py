"""The live dashboard: a running test logged to a viewer and/or an ``.rrd`` file."""

from __future__ import annotations

import os
import time
from collections.abc import Collection, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike, NDArray

from twin.views import webviewer
from twin.views.dashboard.entities import (
    DashboardError,
    EntityLogger,
    FloatArray,
    series_f64,
    times_ns,
)
from twin.views.dashboard.layout import (
    MEASURED_RGB,
    RECORDED_TIMELINE,
    RESIDUAL_RGB,
    SIMULATED_RGB,
    blueprint,
)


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
        self._log = EntityLogger(self._rec, None)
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
        return times_ns(t_ns, "live t_ns")

    def _queue(self, kind: str, t: NDArray[np.int64], values: Mapping[str, ArrayLike]) -> None:
        # Copies: the caller may refill its buffers before the flush.
        vals = {k: series_f64(v, t.size, f"{kind} {k}").copy() for k, v in values.items()}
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
                ch: series_f64(measured_rad[ch], n, f"measured {ch}")
                - series_f64(simulated_rad[ch], n, f"simulated {ch}")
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
