"""A finished test as an ``.rrd`` file: columns sent with ``send_columns``, the default
blueprint stored in the file."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rerun as rr
from numpy.typing import ArrayLike, NDArray
from rerun.components import MarkerShape

from twin.analysis.testrun import TestRun
from twin.views.dashboard.entities import DashboardError, EntityLogger, times_ns
from twin.views.dashboard.layout import EVENT_RGB, MEASURED_RGB, SIMULATED_RGB, blueprint
from twin.views.dashboard.summary import summary_markdown

_MARKED_EVENTS = ("trigger", "release")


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
    t_ns = times_ns(run.t_ns, "run.t_ns")
    rec = rr.RecordingStream(application_id, recording_id=f"{run.test_id}-{os.getpid()}-{id(run)}")
    try:
        rec.save(out, default_blueprint=blueprint(clearances=tuple(run.gaps_m) or
                                                   ("parking_pawl", "final_drive")))
    except Exception as exc:  # rerun raises plain exceptions for unwritable paths
        raise DashboardError(f"{out}: cannot write the Rerun recording: {exc}") from exc
    rr.set_log_time_enabled(False, recording=rec)  # wall-clock of the replay means nothing here
    log = EntityLogger(rec, run.release_t_ns)
    try:
        log.twist("measured", t_ns, run.measured_rad, MEASURED_RGB)
        log.twist("simulated", t_ns, run.simulated_rad, SIMULATED_RGB)
        log.residual(t_ns, run.measured_rad, run.simulated_rad)
        log.measured_mv(t_ns, run.measured_mv)
        log.gaps(t_ns, run.gaps_m)
        if t_ns.size:
            for c, lash in run.lash_m.items():
                log.lash_band(c, lash, int(t_ns[0]), int(t_ns[-1]))
        acc_t = times_ns(run.accel_t_ns, "run.accel_t_ns")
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


def _event_marks(log: EntityLogger, t_ns: NDArray[np.int64], measured: Mapping[str, ArrayLike],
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
