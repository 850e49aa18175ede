"""What runs beside the online twin in ``rigtwin live``: the dashboard feed and the lag account.

:class:`DashboardFeed` is the consumer of the twin's chunks (on the twin's thread or in its child
process): it logs them to a dashboard (any object with ``LiveDashboard``'s methods; this layer
does not import twin.views) in batches and returns the receive stamps of the simulated samples
it has just sent, from which :class:`twin.live.worker.OnlineWorker` measures the lag to the Rerun
stream. :func:`twin_side_results` collects the lag, the tests and the feed's totals the same way
from a child process or a thread.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from daq.errors import RecordingError
from twin.live.online import concat


class DashboardFeed:
    """Runs on the twin thread: each TwinChunk to the dashboard; keeps totals (and arrays).

    The dashboard queues what it is given; this sends the twist and gap series every
    ``send_s`` (one batch per entity) and reports the receive stamps of the simulated samples
    just sent, so the lag measured is the lag to the Rerun stream, not to a queue. The raw mV
    and accelerometer series (no simulated partner; six more entities) go every ``slow_s``.
    A chunk arriving up to ``slack_s`` early counts as due (steps come at a fixed cadence; a
    step a hair early must not wait for the next).
    """

    def __init__(self, dashboard: Any, keep: bool, send_s: float = 0.02, slow_s: float = 0.1,
                 slack_s: float = 0.0) -> None:
        self.dashboard = dashboard
        self.keep = keep
        self.send_s = send_s
        self.slow_s = max(slow_s, send_s)
        self.slack_s = slack_s
        self.chunks: list[Any] = []
        self.measured = 0
        self.simulated = 0
        self.impacts = 0
        self.backfilled = 0
        self._held: list[Any] = []
        self._last_send = self._last_full = time.monotonic()
        self._none = np.zeros(0, dtype=np.int64)

    def _send(self, full: bool = True) -> Any:
        now = time.monotonic()
        full = full or now - self._last_full >= self.slow_s - self.slack_s
        self.dashboard.flush(None if full else FAST_KINDS)
        self._last_send = now
        if full:
            self._last_full = now
        held, self._held = self._held, []
        return np.concatenate(held) if held else self._none

    def on_close(self) -> Any:
        """Send what is held; its receive stamps."""
        return self._none if self.dashboard is None else self._send()

    def __call__(self, chunk: Any) -> Any:
        self._log(chunk)
        if self.dashboard is None:
            return None
        if chunk.simulated.any():
            self._held.append(chunk.rx_t_ns[chunk.simulated])
        if time.monotonic() - self._last_send >= self.send_s - self.slack_s:
            return self._send(full=False)
        return self._none

    def _log(self, chunk: Any) -> None:
        m = chunk.simulated
        self.measured += chunk.size
        self.simulated += int(m.sum())
        self.impacts += len(chunk.impacts)
        if chunk.backfill is not None:
            self.backfilled += chunk.backfill.size
        if self.keep:
            self.chunks.append(chunk)
        dash = self.dashboard
        if dash is None:
            return
        for ev in chunk.events:
            dash.log_event(ev.t_ns, ev.kind, ev.detail)
        if chunk.release is not None:
            dash.log_summary(release_text(chunk.release))
        bf = chunk.backfill
        if bf is not None and bf.size:  # rocking: the fitted hands-on phase, back in time
            dash.log_simulated(bf.t_ns, bf.simulated_rad, bf.gaps_m, bf.measured_rad)
            for imp in bf.impacts:
                dash.log_impact(imp.t_ns, imp.element, imp.side, imp.rel_velocity_m_per_s)
        if chunk.size:
            ok = np.isfinite(chunk.measured_rad["axle_left"])
            if ok.any():
                dash.log_measured(chunk.t_ns[ok], {k: v[ok] for k, v in chunk.measured_rad.items()},
                                  {k: v[ok] for k, v in chunk.measured_mv.items()})
            if m.any():
                dash.log_simulated(chunk.t_ns[m], {k: v[m] for k, v in chunk.simulated_rad.items()},
                                   {k: v[m] for k, v in chunk.gaps_m.items()},
                                   {k: v[m] for k, v in chunk.measured_rad.items()})
        if chunk.accel_t_ns.size:
            dash.log_accel(chunk.accel_t_ns, chunk.accel)
        for imp in chunk.impacts:
            dash.log_impact(imp.t_ns, imp.element, imp.side, imp.rel_velocity_m_per_s)

    def finish(self) -> dict[str, Any]:
        """Close the dashboard; the totals and (when kept) all samples, picklable."""
        if self.dashboard is not None:
            self.dashboard.close()
        return {"measured": self.measured, "simulated": self.simulated, "impacts": self.impacts,
                "backfilled": self.backfilled, "run": concat(self.chunks) if self.keep else None}


#: the dashboard series sent every --dashboard-interval (the others every SLOW_S)
FAST_KINDS = ("measured", "simulated", "residual", "gaps")
SLOW_S = 0.1


def release_text(info: Any) -> str:
    """The dashboard's summary text for a detected release (a ReleaseInfo)."""
    cal = ", ".join(f"{ch} {c['gain_mv_per_rad']:.0f} mV/rad" for ch, c in info.calibration.items())
    return (f"## Live test: {info.experiment or 'mass release'}\n\n"
            f"released at {info.t_ns / 1e9:.6f} s (epoch; {info.refined_by}, "
            f"first seen by {info.source})  \nmasses {info.mass_left_kg:.2f} / "
            f"{info.mass_right_kg:.2f} kg, arm {info.arm_length_m:.3f} m ({info.load_source})  \n"
            f"gains: {cal}" + rocking_text(info))


def rocking_text(info: Any) -> str:
    """The rocking fit's line of a release text; empty for a mass release."""
    fit = getattr(info, "rocking", None)
    if not fit:
        return ""
    return (f"  \nrocking: {fit['rock_cycles']} cycles at {fit['rock_frequency_hz']:.3f} Hz, "
            f"hand torque fitted {fit['hand_torque_nm']:.1f} N m (sine amplitude "
            f"{fit['hand_sine_amplitude_nm']:.1f} N m); the model was run through the rocking "
            "to the hands-off")


def twin_side_results(side: Any, twin: Any, consumer: Any) -> dict[str, Any]:
    """The twin side's results, the same way for a child process and a thread."""
    if consumer is None:  # child process
        res = side.close()
        if res is None:
            raise RecordingError("online twin process returned no result")
        return {"lag": res.lag, "lag_ms": res.lag_ms, "tests": list(res.tests),
                "errors": list(res.errors), "consumer": res.consumer,
                "child_cpu_s": res.process_cpu_s}
    lag = side.close()
    return {"lag": lag, "lag_ms": side.lag_ms(), "tests": list(twin.tests),
            "errors": side.errors + twin.errors, "consumer": consumer.finish(),
            "child_cpu_s": 0.0}
