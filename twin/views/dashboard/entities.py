"""The dashboard's entities written to one Rerun recording stream (file and live alike).

:class:`EntityLogger` sends series as columns (style logged once, static) and instants (events,
impacts, summary) with ``set_time`` + ``log``; the array checks name what does not fit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike, NDArray
from rerun.components import MarkerShape

from twin.errors import OutputError
from twin.views.dashboard.layout import (
    IMPACT_RGB,
    LASH_RGB,
    MEASURED_RGB,
    RECORDED_TIMELINE,
    RELEASE_TIMELINE,
    RESIDUAL_RGB,
    SIGNAL_RGB,
    SIMULATED_RGB,
)

FloatArray = NDArray[np.float64]


class DashboardError(OutputError):
    """Bad input to the dashboard, a recording it cannot write or a viewer that cannot be
    started (an output error: the dashboard is an output of the twin)."""


def series_f64(values: ArrayLike, n: int, what: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (n,):
        raise DashboardError(f"{what}: shape {arr.shape}, expected ({n},) like its t_ns")
    return arr


def times_ns(t_ns: ArrayLike, what: str) -> NDArray[np.int64]:
    arr = np.asarray(t_ns)
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise DashboardError(f"{what}: t_ns must be a 1-D integer array (ns), got "
                             f"{arr.dtype} {arr.shape}")
    return arr.astype(np.int64)


class EntityLogger:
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
            self.line(f"/{kind}/{ch}", t_ns, series_f64(v, t_ns.size, f"{kind} {ch}"),
                      f"{kind} {ch}", rgb)

    def measured_mv(self, t_ns: NDArray[np.int64], values: Mapping[str, ArrayLike]) -> None:
        for i, (ch, v) in enumerate(values.items()):
            self.line(f"/measured_mv/{ch}", t_ns, series_f64(v, t_ns.size, f"measured_mv {ch}"),
                      f"{ch} (mV)", SIGNAL_RGB[i % len(SIGNAL_RGB)])

    def residual(self, t_ns: NDArray[np.int64], measured: Mapping[str, ArrayLike],
                 simulated: Mapping[str, ArrayLike]) -> None:
        for ch in simulated:
            if ch not in measured:
                continue
            r = (series_f64(measured[ch], t_ns.size, f"measured {ch}")
                 - series_f64(simulated[ch], t_ns.size, f"simulated {ch}"))
            self.line(f"/residual/{ch}", t_ns, r, f"residual {ch}", RESIDUAL_RGB)

    def gaps(self, t_ns: NDArray[np.int64], gaps_m: Mapping[str, ArrayLike]) -> None:
        for c, v in gaps_m.items():
            self.line(f"/gaps/{c}", t_ns, series_f64(v, t_ns.size, f"gap {c}"), f"{c} x",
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
            self.line(f"/accel/{kind}/{sig}", t_ns, series_f64(v, t_ns.size, f"accel {sig}"),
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
