"""The twin in step with a test: decoded samples in, simulated samples at the measured times out.

:class:`OnlineTwin` consumes :class:`daq.codec.DecodedSample` (live from a recorder listener, or
from an MCAP file) and, once per :meth:`OnlineTwin.step`, returns a :class:`TwinChunk` holding
the STRAIN samples received since the last step, in mV and rad, and for every sample after the
release its simulated partner.

* **Release**: armed, it watches for the magnet falling edge in RIG_STATUS or a bar-end
  accelerometer above threshold (:class:`daq.trigger.ReleaseDetector`), or is told by a
  recorder ``release``/``trigger`` event. The first of these is a candidate only: the release
  instant is refined on the 2 kHz accelerometer data: the first sample whose deviation from
  the pre-release baseline exceeds ``onset_sigma`` noise deviations has moved, the one before
  has not, and the release is put halfway between them (the same estimate as
  :mod:`twin.analysis.measured` makes from a whole recording).
* **Model start**: the load from the last status message before the release (masses, arm) gives
  the experiment's static equilibrium (:func:`twin.experiments.registry.build_experiment`), with
  zero velocity.
* **Rocking** (``experiment="rocking"``, or ``"auto"`` with RIG_STATUS reporting the rocking
  state before the release): the offsets come from the rest before the hands went
  on, the hand torque is fitted on the history and the model is run through the rocking to the
  hands-off; that run reaches the consumer once, as the chunk's ``backfill``
  (:mod:`twin.live.rocking`).
* **Stepping**: each step advances :class:`twin.solvers.exact.solver.ExactSolver` from the carried
  state (angles, velocities, contact state) over the new samples' times; the closed-form motion is
  restarted exactly, so chunked stepping equals one long run (tests/twin/live/test_online.py).
* **Sensors**: mV -> rad is ``(mv - offset) / gain``; the gain from the sensor map (default
  the nominal one), the offset from the pre-release mean so that the loaded measured twist
  equals the model's loaded twist.

``time_scale`` is test seconds per recorded second (the emulator's ``rate_scale``; 1 on the rig).
Nothing here does I/O except :func:`replay_online` (a recording fed through the online twin as
if live). :class:`twin.live.worker.OnlineWorker` runs a twin on its own thread behind a queue, so
a recorder's receive thread only pays for a queue put. The records (:class:`OnlineConfig`,
:class:`ReleaseInfo`, :class:`TwinChunk`, :func:`concat`) are :mod:`twin.live.records`, the
gains, channel rows and schedule shift :mod:`twin.live.maps`; both are importable from here too.
"""

from __future__ import annotations

import importlib
import itertools
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.codec import CodecEvent, DecodedSample
from daq.mcapio import iter_samples
from daq.trigger import ReleaseDetector, TriggerConfig
from twin.analysis.testrun import (
    ACCEL_SIGNALS,
    STRAIN_SIGNALS,
    TEST_STATE_ROCKING,
    TWIST_CHANNELS,
    MarkedEvent,
    SimImpact,
)
from twin.errors import SolverError
from twin.experiments.registry import ExperimentSetup, build_experiment
from twin.live.maps import channel_row, nominal_gains, shifted_schedule
from twin.live.maps import gains_from_sensor_map as gains_from_sensor_map  # re-exported
from twin.live.records import FloatArray as FloatArray  # re-exported
from twin.live.records import IntArray as IntArray  # re-exported
from twin.live.records import OnlineConfig as OnlineConfig  # re-exported
from twin.live.records import ReleaseInfo as ReleaseInfo  # re-exported
from twin.live.records import TwinChunk as TwinChunk  # re-exported
from twin.live.records import concat as concat  # re-exported
from twin.live.rocking import Backfill, fit_rocking, history_arrays, rest_before_hands_on
from twin.model.system import System
from twin.powertrain.models import get_model
from twin.solvers.exact.solver import ExactSolver

State = tuple[int, ...]


@dataclass
class _Test:
    """State of the running test (mutable, private)."""

    release: ReleaseInfo
    setup: ExperimentSetup
    offset_mv: dict[str, float]
    gain: dict[str, float]
    theta: FloatArray
    omega: FloatArray
    state: State
    t_s: float = 0.0  # model time reached
    shift_s: float = 0.0  # model time at the release (rocking: the hands-on span)
    impacts: list[SimImpact] = field(default_factory=list)


class OnlineTwin:
    """Follow a test sample by sample (see module docstring); not thread-safe.

    Parameters
    ----------
    system : the model (default: the registered ``rig``).
    config : release detection, timing and fallbacks.
    sensor_map : anything with ``to_rad(channel, mv)`` (twin.analysis.calibration.SensorMap); only
    its gains
        are used, the offsets come from the pre-release mean. Default: the nominal map.
    solver : an ExactSolver of ``system`` to reuse (its regime tables cost ~0.2 s to build).
    """

    def __init__(self, system: System | None = None, *, config: OnlineConfig | None = None,
                 sensor_map: Any = None, solver: ExactSolver | None = None) -> None:
        self.system = system if system is not None else get_model("rig")
        self.config = cfg = config or OnlineConfig()
        if sensor_map is None:
            self._gains, self._gain_source = nominal_gains()
        else:
            self._gains, self._gain_source = gains_from_sensor_map(sensor_map), "sensor map"
        self.solver = solver if solver is not None else ExactSolver(self.system)
        self._rows = {ch: channel_row(self.system, "twist_" + ch) for ch in TWIST_CHANNELS}
        n = self.system.n_dof
        self._g = np.array([c.gap_vector(n) for c in self.system.clearances]).reshape(-1, n)
        self._clearances = tuple(c.name for c in self.system.clearances)
        self._detector = ReleaseDetector(TriggerConfig(
            accel_threshold_m_per_s2=cfg.accel_threshold_m_per_s2))
        self._ns_per_test_s = 1e9 / cfg.time_scale
        self._may_rock = cfg.experiment in ("rocking", "auto")
        ring_s = max(cfg.ring_s, cfg.rocking_history_s) if self._may_rock else cfg.ring_s
        self._ring_ns = round(ring_s * self._ns_per_test_s)
        self._release_ring_ns = round(cfg.ring_s * self._ns_per_test_s)
        # pre-release history: (t_ns, values) of STRAIN; (t_ns, bar values) of ACCEL
        self._strain_ring: deque[tuple[int, tuple[float, float, float]]] = deque()
        self._accel_ring: deque[tuple[int, tuple[float, ...]]] = deque()
        self._pending: list[tuple[int, int, tuple[float, float, float]]] = []
        self._accel_new: list[tuple[int, tuple[float, ...]]] = []
        self._events: list[MarkedEvent] = []
        self._status: dict[str, float] | None = None
        self._prev_status: dict[str, float] | None = None  # the edge's status says "released"
        self._setups: dict[tuple[str, float, float, float], ExperimentSetup] = {}
        self._candidate: tuple[int, str] | None = None
        self._last_accel_ns: int | None = None
        self._last_strain_ns: int | None = None
        self.test: _Test | None = None
        self.tests: list[ReleaseInfo] = []
        self.errors: list[str] = []
        self._new_release: ReleaseInfo | None = None
        self._new_backfill: Backfill | None = None
        self._bar = tuple(s for s in ACCEL_SIGNALS if s.startswith("bar_"))
        self._warm_up()

    def _warm_up(self) -> None:
        """One tiny run, so the compiled kernel is loaded before the first live chunk (and the
        rocking fit's modules, ~0.3 s to import, before the first hands-off)."""
        if self._may_rock:  # lazy: start-up, for a test that may never rock (fit_rocking)
            importlib.import_module("twin.analysis.replay")
        setup = self._setup_for(*self._fallback_load())
        self.solver.run(setup.theta0_rad, setup.omega0_rad_per_s, setup.state0,
                        setup.schedule_t_s, setup.schedule_torque_nm, np.array([1e-4]), 1e-4)

    # ----------------------------------------------------------------- input
    @property
    def armed(self) -> bool:
        """Waiting for a release (no test running, none pending)."""
        return self.test is None and self._candidate is None

    def feed(self, item: DecodedSample | CodecEvent | Any) -> None:
        """Take one decoded sample or event (a CodecEvent or a daq.mcapio.Event); cheap."""
        if not isinstance(item, DecodedSample):
            kind = getattr(item, "kind", "")
            if kind in ("release", "trigger") and self.armed:
                self._candidate = (int(item.t_ns), "event:" + kind)
            return
        msg = item.message
        if msg == "STRAIN":
            v = item.values
            vals = (float(v[STRAIN_SIGNALS["axle_left"]]), float(v[STRAIN_SIGNALS["axle_right"]]),
                    float(v[STRAIN_SIGNALS["output_shaft"]]))
            self._pending.append((item.t_ns, item.rx_t_ns, vals))
            self._last_strain_ns = item.t_ns
            self._maybe_start()
            return
        if msg == "ACCEL":
            vals_a = tuple(float(item.values.get(s, math.nan)) for s in ACCEL_SIGNALS)
            self._accel_new.append((item.t_ns, vals_a))
            if self.test is None:
                self._accel_ring.append((item.t_ns, vals_a))
                self._trim(self._accel_ring, item.t_ns)
            self._last_accel_ns = item.t_ns
        elif msg == "RIG_STATUS" and self.test is None and self._candidate is None:
            self._prev_status, self._status = self._status, dict(item.values)
        for det in self._detector.feed(item):
            if self.armed:
                self._candidate = (det.t_ns, det.kind)
        self._maybe_start()

    def _maybe_start(self) -> None:
        # started here, not in step(), so the outcome does not depend on how items are batched
        if self._candidate is not None and self.test is None and self._ready(self._candidate[0]):
            self._start(*self._candidate)

    def _trim(self, ring: deque[Any], now_ns: int) -> None:
        while ring and ring[0][0] < now_ns - self._ring_ns:
            ring.popleft()

    # ----------------------------------------------------------------- load and release
    def _rocking(self) -> bool:
        """Is the test that is being released a rocking test (see OnlineConfig.experiment)?"""
        exp = self.config.experiment
        return exp == "rocking" or (exp == "auto" and any(
            st is not None and st.get("test_state") == TEST_STATE_ROCKING
            for st in (self._status, self._prev_status)))

    def _experiment(self) -> str:
        exp = self.config.experiment
        if exp != "auto":
            return exp
        if self._rocking():
            return "rocking"
        # the reported masses load the model either way; the name follows twin.analysis.measured's
        # rule
        st = self._status or {}
        heavier = max(float(st.get("mass_left_kg", 20.0)), float(st.get("mass_right_kg", 20.0)))
        return "mass-release-2" if heavier >= 12.5 else "mass-release-1"

    def _fallback_load(self) -> tuple[float, float, float]:
        cfg = self.config
        probe = build_experiment(self._experiment(), self.system)
        arm = cfg.arm_length_m if cfg.arm_length_m is not None else probe.parameters[
            "arm_length_m"]
        return (cfg.mass_left_kg if cfg.mass_left_kg is not None
                else probe.parameters["mass_left_kg"],
                cfg.mass_right_kg if cfg.mass_right_kg is not None
                else probe.parameters["mass_right_kg"], arm)

    def _setup_for(self, m_l: float, m_r: float, arm: float) -> ExperimentSetup:
        exp = self._experiment()
        key = (exp, m_l, m_r, arm)
        setup = self._setups.get(key)
        if setup is None:
            setup = self._setups[key] = build_experiment(
                exp, self.system, mass_left_kg=m_l, mass_right_kg=m_r, arm_length_m=arm,
                duration_s=self.config.duration_s)
        return setup

    def _load(self) -> tuple[float, float, float, str]:
        st = self._status
        if st is not None and all(k in st for k in ("mass_left_kg", "mass_right_kg",
                                                    "arm_length_m")):
            return (float(st["mass_left_kg"]), float(st["mass_right_kg"]),
                    float(st["arm_length_m"]), "status")
        return (*self._fallback_load(), "config")

    def _ready(self, cand_ns: int) -> bool:
        after = round(self.config.onset_after_s * self._ns_per_test_s)
        if self._last_accel_ns is not None and self._last_accel_ns >= cand_ns + after:
            return True
        # no accelerometer data coming: do not wait longer than the onset search
        late = round(self.config.onset_search_s * self._ns_per_test_s)
        return self._last_strain_ns is not None and self._last_strain_ns >= cand_ns + late

    def refine_release(self, cand_ns: int) -> tuple[int, str]:
        """Release time (ns) from the accelerometer onset near a candidate, and how it was found."""
        cfg = self.config
        if not self._accel_ring:
            return cand_ns, "candidate"
        # the last ring_s before the candidate (a rocking history is longer), oldest first
        since = cand_ns - self._release_ring_ns
        recent = list(itertools.takewhile(lambda x: x[0] >= since, reversed(self._accel_ring)))
        recent.reverse()
        if not recent:
            return cand_ns, "candidate"
        t = np.array([a[0] for a in recent], dtype=np.int64)
        bars = [ACCEL_SIGNALS.index(s) for s in self._bar]
        a = np.array([[a[1][i] for i in bars] for a in recent]).T  # (2, m)
        lo = cand_ns - round(cfg.onset_search_s * self._ns_per_test_s)
        hi = cand_ns + round(cfg.onset_after_s * self._ns_per_test_s)
        base = t < lo
        look = np.flatnonzero((t >= lo) & (t <= hi))
        if base.sum() < 10 or look.size == 0:
            return cand_ns, "candidate"
        mean = np.nanmean(a[:, base], axis=1, keepdims=True)
        std = np.nanstd(a[:, base], axis=1, keepdims=True)
        level = np.maximum(cfg.onset_sigma * std, cfg.onset_floor_m_per_s2)
        over = np.flatnonzero((np.abs(a[:, look] - mean) > level).any(axis=0))
        if over.size == 0:
            return cand_ns, "candidate"
        k = int(look[over[0]])
        # halfway between the last quiet sample and the first moved one (as twin.analysis.measured
        # does)
        return int((t[k - 1] + t[k]) // 2), "accel onset"

    def _start(self, cand_ns: int, source: str) -> None:
        cfg = self.config
        rel_ns, how = self.refine_release(cand_ns)
        m_l, m_r, arm, load_src = self._load()
        setup = self._setup_for(m_l, m_r, arm)
        pre_lo = rel_ns - round(cfg.pre_mean_s * self._ns_per_test_s)
        pre = [v for t, v in self._strain_ring if pre_lo <= t < rel_ns]
        pre += [v for t, _, v in self._pending if pre_lo <= t < rel_ns]
        if not pre:
            self.errors.append(f"release at {rel_ns} ns: no STRAIN samples before it; "
                               "zero offsets unknown, test skipped")
            self._candidate = None
            return
        means = np.mean(np.array(pre), axis=0)
        offset_source = "offset from the pre-release mean"
        rocking: dict[str, Any] | None = None
        is_rocking = self._rocking()
        if is_rocking:
            hist_t, hist_mv = history_arrays(
                [(t, v) for t, v in self._strain_ring if t < rel_ns]
                + [(t, v) for t, _, v in self._pending if t < rel_ns])
            rest = rest_before_hands_on(hist_t, hist_mv, rel_ns, rest_min_s=cfg.rocking_rest_min_s,
                                        pre_mean_s=cfg.pre_mean_s,
                                        ns_per_s=self._ns_per_test_s)
            if isinstance(rest, str):
                self.errors.append(rest)
                self._candidate = None
                return
            means, offset_source = rest, "offset from the rest level before the hands went on"
        offsets, calib = {}, {}
        for i, ch in enumerate(("axle_left", "axle_right", "output_shaft")):
            gain = self._gains[ch]
            loaded = float(self._rows[ch] @ setup.theta0_rad)
            offsets[ch] = float(means[i]) - gain * loaded
            calib[ch] = {"channel": ch, "signal": STRAIN_SIGNALS[ch], "offset_mv": offsets[ch],
                         "gain_mv_per_rad": gain,
                         "source": f"{self._gain_source}; {offset_source}"}
        theta, omega = setup.theta0_rad.copy(), setup.omega0_rad_per_s.copy()
        state, shift = tuple(int(s) for s in setup.state0), 0.0
        if is_rocking:
            start = fit_rocking(hist_t, hist_mv, rel_ns, system=self.system,
                                solver=self.solver,
                                rest=setup, load=(m_l, m_r, arm), offsets_mv=offsets,
                                gains_mv_per_rad=self._gains, rows=self._rows,
                                gap_rows=self._g, duration_s=cfg.duration_s,
                                ns_per_s=self._ns_per_test_s)
            if isinstance(start, str):
                self.errors.append(start)
                self._candidate = None
                return
            setup, rocking, shift = start.setup, start.fit, start.shift_s
            theta, omega, state = start.theta_rad, start.omega_rad_per_s, start.state
            self._new_backfill = start.backfill
        info = ReleaseInfo(rel_ns, cand_ns, source, how, m_l, m_r, arm, load_src, calib,
                           rocking, self._experiment())
        self.test = _Test(info, setup, offsets, dict(self._gains), theta, omega, state,
                          t_s=shift, shift_s=shift)
        self.tests.append(info)
        self._new_release = info
        self._candidate = None
        self._strain_ring.clear()
        self._accel_ring.clear()
        self._events.append(MarkedEvent(rel_ns, "release",
                                        f"refined by {how} from {source} at {cand_ns} ns"))

    # ----------------------------------------------------------------- stepping
    def step(self) -> TwinChunk:
        """Simulate every STRAIN sample received since the last step; returns them all."""
        hold = self._candidate is not None and self.test is None
        pending = [] if hold else self._pending
        if not hold:
            self._pending = []
        k = len(pending)
        t_ns = np.fromiter((p[0] for p in pending), dtype=np.int64, count=k)
        rx_ns = np.fromiter((p[1] for p in pending), dtype=np.int64, count=k)
        mv = np.array([p[2] for p in pending], dtype=float).reshape(k, 3).T
        names = ("axle_left", "axle_right", "output_shaft")
        measured_mv = {ch: mv[i] for i, ch in enumerate(names)}
        sim_mask = np.zeros(k, dtype=bool)
        sim = {ch: np.full(k, math.nan) for ch in TWIST_CHANNELS}
        gaps = {c: np.full(k, math.nan) for c in self._clearances}
        impacts: tuple[SimImpact, ...] = ()
        test = self.test
        if test is None:
            offsets = self._provisional_offsets()
            self._strain_ring.extend((p[0], p[2]) for p in pending)
            if pending:
                self._trim(self._strain_ring, pending[-1][0])
            gain = self._gains
        else:
            offsets, gain = test.offset_mv, test.gain
            impacts = self._advance(test, t_ns, sim_mask, sim, gaps)
        measured_rad = {ch: (measured_mv[ch] - offsets[ch]) / gain[ch] if ch in offsets
                        else np.full(k, math.nan) for ch in TWIST_CHANNELS}
        acc = self._accel_new
        self._accel_new = []
        m = len(acc)
        accel_t = np.fromiter((a[0] for a in acc), dtype=np.int64, count=m)
        av = np.array([a[1] for a in acc], dtype=float).reshape(m, len(ACCEL_SIGNALS)).T
        events, self._events = tuple(self._events), []
        release, self._new_release = self._new_release, None
        backfill, self._new_backfill = self._new_backfill, None
        return TwinChunk(t_ns, rx_ns, measured_mv, measured_rad, sim_mask, sim, gaps, impacts,
                         accel_t, {s: av[i] for i, s in enumerate(ACCEL_SIGNALS)}, events,
                         release, backfill)

    def _provisional_offsets(self) -> dict[str, float]:
        """Offsets as they would be at a release now (empty before any status message)."""
        if self._status is None or not self._strain_ring:
            return {}
        m_l, m_r, arm, _ = self._load()
        setup = self._setup_for(m_l, m_r, arm)
        span = round(self.config.pre_mean_s * self._ns_per_test_s)
        if self._rocking():  # the rest before the hands go on: the oldest history
            lo = self._strain_ring[0][0] + span
            win = [v for _, v in itertools.takewhile(lambda x: x[0] < lo, self._strain_ring)]
        else:  # scanned from the newest end: the history is long
            lo = self._strain_ring[-1][0] - span
            win = [v for _, v in itertools.takewhile(lambda x: x[0] >= lo,
                                                     reversed(self._strain_ring))]
        means = np.mean(np.array(win), axis=0)
        return {ch: float(means[i]) - self._gains[ch] * float(self._rows[ch] @ setup.theta0_rad)
                for i, ch in enumerate(("axle_left", "axle_right", "output_shaft"))}

    def _advance(self, test: _Test, t_ns: IntArray, mask: NDArray[np.bool_],
                 sim: dict[str, FloatArray], gaps: dict[str, FloatArray]
                 ) -> tuple[SimImpact, ...]:
        """Run the exact solver over the samples at or after the release (in place)."""
        rel = test.release.t_ns
        t_s = (t_ns - rel).astype(float) / self._ns_per_test_s
        sel = np.flatnonzero((t_s >= 0.0) & (t_s <= self.config.duration_s))
        if sel.size == 0:
            self._maybe_finish(test, t_s)
            return ()
        t_model = t_s[sel] + test.shift_s
        # a sample stamped before the carried time (codec re-anchoring) gets the current state
        t_rel = np.maximum(t_model, test.t_s) - test.t_s
        span = float(t_rel[-1])
        if span > 0.0:
            times, torques = shifted_schedule(test.setup, test.t_s, span)
            try:
                raw = self.solver.run(test.theta, test.omega, test.state, times, torques,
                                      t_rel, span)
            except SolverError as exc:
                self.errors.append(f"test released at {rel} ns: {exc}; twin stopped")
                self.test = None
                return ()
            theta = raw.theta_rad
            new: list[SimImpact] = []
            for e in raw.events:
                if e.new_side != 0:
                    new.append(SimImpact(rel + round((test.t_s - test.shift_s + e.t_s)
                                                     * self._ns_per_test_s),
                                         self._clearances[e.clearance], e.new_side,
                                         e.rel_velocity_m_per_s))
            test.theta = theta[:, -1].copy()
            test.omega = raw.omega_rad_per_s[:, -1].copy()
            test.state = tuple(int(s) for s in raw.states[-1])
            test.t_s += span
            test.impacts += new
        else:
            theta = np.repeat(test.theta[:, None], sel.size, axis=1)
            new = []
        mask[sel] = True
        for ch in TWIST_CHANNELS:
            sim[ch][sel] = self._rows[ch] @ theta
        for i, c in enumerate(self._clearances):
            gaps[c][sel] = self._g[i] @ theta
        self._maybe_finish(test, t_s)
        return tuple(new)

    def _maybe_finish(self, test: _Test, t_s: FloatArray) -> None:
        if t_s.size and float(t_s[-1]) > self.config.duration_s:
            self._events.append(MarkedEvent(
                test.release.t_ns + round(self.config.duration_s * self._ns_per_test_s),
                "twin_end", f"{len(test.impacts)} simulated impacts"))
            self.test = None

    def process(self, items: Iterable[DecodedSample | CodecEvent | Any],
                every: int = 64) -> list[TwinChunk]:
        """Feed ``items`` and step after every ``every`` STRAIN samples (and at the end)."""
        out: list[TwinChunk] = []
        n = 0
        for item in items:
            self.feed(item)
            if isinstance(item, DecodedSample) and item.message == "STRAIN":
                n += 1
                if n % every == 0:
                    out.append(self.step())
        out.append(self.step())
        while self._pending and self._candidate is not None:  # recording ended while pending
            self._start(*self._candidate)
            out.append(self.step())
        return out


def replay_online(path: Any, twin: OnlineTwin | None = None, every: int = 64) -> TwinChunk:
    """Run an OnlineTwin over an MCAP recording's samples as if they arrived live."""
    twin = twin or OnlineTwin()
    return concat(twin.process(iter_samples(path, ["STRAIN", "ACCEL", "RIG_STATUS"]), every))

