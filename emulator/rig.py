"""Rig emulator: puts a realistic mass-release (or rocking) test on any python-can bus in real time.

The test is computed offline first (:class:`emulator.plant.Plant`, a rig of its own, seeded),
then passed through a sensor model and packed into DBC frames; :meth:`RigEmulator.run` streams the
frame schedule with absolute-time scheduling (``perf_counter``; sleep only, so a recorder thread
in the same process keeps the GIL) and returns the ground truth: every frame as sent, the
release time and every injected fault.

Sensor model (all seeded): per-gauge bridge gain (mV/rad) and offset, white noise, ADC
quantisation to the DBC scale with clipping (overload/clipped flags), a small sensor delay, and an
accelerometer resonance (1.2-1.8 kHz, lightly damped) rung by the magnet release and by every
impact. The resonance is sampled without an anti-alias filter, as the paper's clipped pinion
accelerometer was.

Timeline (test time ``t_s``): frames from ``-pre_s`` to ``post_s``; the RIG_STATUS magnet edge is
at 0 (on a status tick) and the masses drop at ``SensorParams.status_lead_s`` (default 0, so the
edge and the bar-end accelerometer spike mark the release to within one sample); the hidden
truth (:meth:`RigEmulator.ground_truth`) says where. With ``rate_scale`` < 1 the whole test runs
slower on the wire (each frame
still carries the next counter and the sample of its real sample time); the recorder then needs
``--sample-rate MSG=HZ`` as given by :func:`sample_rate_overrides`.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import pickle
import threading
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

import can
import numpy as np
from can.interfaces.virtual import VirtualBus
from numpy.typing import NDArray

import twin.experiments.definitions
from daq.codec import load_dbc
from daq.errors import BusError, ConfigError
from daq.play import enter_realtime, leave_realtime
from daq.schema import DEFAULT_DBC
from emulator.config import EmulatorConfig, EmulatorReport, SentFrame
from emulator.faults import (
    FAULT_KINDS,
    UNKNOWN_IDS,
    InjectedFault,
    ScheduledFrame,
    inject_faults,
)
from emulator.plant import (
    TEST_STATE_RELEASED,
    EmulatedTest,
    Plant,
    PlantOutput,
    PlantParams,
    get_experiment,
)
from emulator.sensors import SensorParams, damped_ring, pack_frames, quantise
from emulator.truth import EmulatorTruth, GaugeTruth, plant_truth

FloatArray = NDArray[np.float64]

__all__ = [
    "FAULT_KINDS",
    "UNKNOWN_IDS",
    "EmulatorConfig",
    "EmulatorReport",
    "EmulatorTruth",
    "InjectedFault",
    "RigEmulator",
    "ScheduledFrame",
    "SensorParams",
    "SentFrame",
    "sample_rate_overrides",
]  # fmt: skip


@lru_cache(maxsize=8)
def _hidden_plant(seed: int, params: PlantParams) -> Plant:
    """One plant per seed, so repeated tests reuse the offline simulation."""
    return Plant.hidden(seed, params)


def sample_rate_overrides(rate_scale: float, dbc_path: Path = DEFAULT_DBC) -> dict[str, float]:
    """``--sample-rate`` overrides a recorder needs for an emulator at ``rate_scale``."""
    db = load_dbc(dbc_path)
    return {name: hz * rate_scale for name, hz in _rates(db).items()}


def _rates(db: Any) -> dict[str, float]:
    out = {}
    for m in db.messages:
        attrs = m.dbc.attributes if m.dbc is not None else {}
        if "SampleRateHz" in attrs:
            out[m.name] = float(attrs["SampleRateHz"].value)
    return out


#: the steps of computing a plan, as :meth:`RigEmulator.plan` reports them: the plant at the
#: strain gauges' sample times, their frames, the plant at the accelerometers', their frames and
#: the status frames (a cached plan is all of them at once)
PLAN_STEPS = 4


class RigEmulator:
    """Emulated rig on a python-can bus (the bus is not owned; close() only stops streaming).

    Parameters
    ----------
    bus : any python-can bus (``virtual`` for tests, socketcan vcan0 on the rig); ``None`` to
        only compute the plan (:attr:`schedule`, :attr:`sensor_values`).
    config : experiment, seed, timing and faults.
    plant : override the hidden plant (default: rig number ``config.seed``, 0 the nominal rig).
    """

    def __init__(
        self,
        bus: can.BusABC | None,
        config: EmulatorConfig | None = None,
        *,
        plant: Plant | None = None,
    ) -> None:
        self.bus = bus
        if isinstance(bus, VirtualBus):
            # let the frames keep the wire times the nodes stamp on them (see _stream)
            bus.preserve_timestamps = True
        self.config = config or EmulatorConfig()
        self.test: EmulatedTest = get_experiment(self.config.experiment)
        self._custom_plant = plant is not None
        self.plant = plant or _hidden_plant(self.config.seed, self.config.plant)
        self.db = load_dbc(self.config.dbc_path)
        self._rng = np.random.default_rng(np.random.SeedSequence([self.config.seed, 0x5E75]))
        self._schedule: tuple[ScheduledFrame, ...] | None = None
        self._faults: tuple[InjectedFault, ...] = ()
        self.sensor_values: dict[str, dict[str, FloatArray]] = {}
        self.truth: dict[str, PlantOutput] = {}
        self._gauges: tuple[GaugeTruth, ...] = ()
        self._accel_delay_s = self.config.sensor.accel_delay_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._report: EmulatorReport | None = None
        self._error: BaseException | None = None
        self._closed = False

    # -- context manager ------------------------------------------------------------------
    def __enter__(self) -> RigEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop streaming (if running) and wait for the sender thread; safe to call twice."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._closed = True

    # -- plan -----------------------------------------------------------------------------
    @property
    def schedule(self) -> tuple[ScheduledFrame, ...]:
        """Every frame to send, sorted by test time (faults applied)."""
        return self.plan()

    def plan(self, progress: Callable[[int], None] | None = None
             ) -> tuple[ScheduledFrame, ...]:
        """Compute (or load from the cache) the plan: :attr:`schedule`. ``progress`` is told
        each of the :data:`PLAN_STEPS` steps as it is done (all at once for a cached or an
        already computed plan)."""
        if self._schedule is None:
            cached = self._load_cached()
            if cached is None:
                self._schedule = self._build(progress)
                self._store_cached()
                return self._schedule
            (self._schedule, self._faults, self.sensor_values, self._gauges,
             self._accel_delay_s) = cached
        if progress is not None:
            progress(PLAN_STEPS)
        return self._schedule

    # -- plan cache (I/O at the edge; a failed read or write only costs a re-simulation) ----
    def _cache_path(self) -> Path | None:
        c = self.config
        if c.cache_dir is None or self._custom_plant:
            return None
        h = hashlib.sha256()
        relevant = (c.experiment, c.seed, c.pre_s, c.post_s, c.faults, c.test_id, c.sensor,
                    c.plant, c.drop_frames, c.unknown_burst_frames, c.counter_jump)
        h.update(repr(relevant).encode())
        here = Path(__file__)
        physics = sorted(here.with_name("physics").glob("*.py"))
        for f in (Path(c.dbc_path), here, here.with_name("plant.py"),
                  here.with_name("sensors.py"), here.with_name("faults.py"),
                  here.with_name("config.py"), *physics,
                  Path(twin.experiments.definitions.__file__)):
            with contextlib.suppress(OSError):
                h.update(f.read_bytes())
        return Path(c.cache_dir) / f"plan-{c.experiment}-{c.seed}-{h.hexdigest()[:16]}.pickle"

    def _load_cached(self) -> Any:
        path = self._cache_path()
        if path is None or not path.is_file():
            return None
        try:
            with open(path, "rb") as fh:
                return pickle.load(fh)
        except Exception:  # stale or damaged cache entry: simulate again
            return None

    def _store_cached(self) -> None:
        path = self._cache_path()
        if path is None:
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            with open(tmp, "wb") as fh:
                pickle.dump((self._schedule, self._faults, self.sensor_values, self._gauges,
                             self._accel_delay_s), fh)
            os.replace(tmp, path)
        except OSError:
            pass

    @property
    def faults(self) -> tuple[InjectedFault, ...]:
        _ = self.schedule
        return self._faults

    def _grid(self, rate_hz: float) -> tuple[NDArray[np.int64], FloatArray]:
        c = self.config
        k = np.arange(math.ceil(-c.pre_s * rate_hz - 1e-9), math.floor(c.post_s * rate_hz) + 1)
        return k, k / rate_hz

    def _build(self, progress: Callable[[int], None] | None = None
               ) -> tuple[ScheduledFrame, ...]:
        s, rng = self.config.sensor, self._rng
        step = progress or (lambda n: None)
        rates = _rates(self.db)
        frames: list[ScheduledFrame] = []
        # -- STRAIN ------------------------------------------------------------------------
        # plant time = test time - the drop instant (the status edge is test time 0)
        drop = s.status_lead_s
        msg = self.db.get_message_by_name("STRAIN")
        k, t = self._grid(rates["STRAIN"])
        delay = s.strain_delay_s * (1.0 + 0.2 * rng.uniform(-1, 1))
        out = self.plant.simulate(self.test, t - delay - drop)
        step(1)
        self.truth["STRAIN"] = out
        spread = 1.0 + s.strain_gain_spread * rng.uniform(-1, 1, 3)
        if self.config.seed == 0:  # the nominal rig has the datasheet gains
            spread = np.ones(3)
        gains = np.array(s.strain_gain_mv_per_rad) * spread * np.array(s.bridge_sign)
        offsets = s.strain_offset_mv * rng.standard_normal(3)
        twists = (out.twist_output_shaft_rad, out.twist_axle_left_rad, out.twist_axle_right_rad)
        names = ("output_shaft_mV", "axle_left_mV", "axle_right_mV")
        flags = ("overload_output_shaft", "overload_axle_left", "overload_axle_right")
        self._gauges = tuple(
            GaugeTruth(ch, nm, float(g), float(o), s.strain_noise_mv, float(delay))
            for ch, nm, g, o in zip(("output_shaft", "axle_left", "axle_right"), names, gains,
                                    offsets, strict=True)
        )  # fmt: skip
        phys = {
            nm: g * tw + o + s.strain_noise_mv * rng.standard_normal(len(t))
            for nm, g, tw, o in zip(names, gains, twists, offsets, strict=True)
        }
        frames += self._frames(msg, k, t, phys, dict(zip(names, flags, strict=True)))
        step(1)
        # -- ACCEL -------------------------------------------------------------------------
        msg = self.db.get_message_by_name("ACCEL")
        k, t = self._grid(rates["ACCEL"])
        delay = s.accel_delay_s * (1.0 + 0.2 * rng.uniform(-1, 1))
        self._accel_delay_s = float(delay)
        ta = t - delay - drop  # plant time of each accelerometer sample
        out = self.plant.simulate(self.test, ta)
        step(1)
        self.truth["ACCEL"] = out
        f_res = rng.uniform(*s.accel_resonance_hz, size=3)
        zeta = s.accel_resonance_damping
        ring = [np.zeros(len(t)) for _ in range(3)]
        # the bar springs back when the magnet lets go: a broadband knock in the direction of
        # the acceleration step (load removed, against the masses' pull), plus some ringing
        knock = -self.plant.sign * s.release_shock_m_per_s2
        after = ta > 0
        for ch in (0, 1):
            ring[ch][after] += knock * np.exp(-ta[after] / s.release_shock_decay_s)
            ring[ch] += damped_ring(ta, 0.0, 0.3 * knock, f_res[ch], zeta)
        ring_gain = (
            s.impact_ring_bar_per_m_per_s,
            s.impact_ring_bar_per_m_per_s,
            s.impact_ring_pinion_per_m_per_s,
        )
        for imp in out.impacts:
            v = abs(imp.rel_velocity_m_per_s)
            for ch in range(3):
                ring[ch] += damped_ring(ta, imp.t_s, ring_gain[ch] * v, f_res[ch], zeta)
        base = (
            out.bar_left_accel_m_per_s2,
            out.bar_right_accel_m_per_s2,
            out.pinion_tangential_accel_m_per_s2,
        )
        names = ("bar_left_m_per_s2", "bar_right_m_per_s2", "pinion_tangential_m_per_s2")
        flags = ("clipped_bar_left", "clipped_bar_right", "clipped_pinion")
        phys = {
            nm: b + r + s.accel_noise_m_per_s2 * rng.standard_normal(len(t))
            for nm, b, r in zip(names, base, ring, strict=True)
        }
        frames += self._frames(msg, k, t, phys, dict(zip(names, flags, strict=True)))
        # -- RIG_STATUS --------------------------------------------------------------------
        frames += self._status_frames()
        frames.sort(key=lambda f: f.t_s)
        frames = self._inject(frames)
        step(1)
        return tuple(frames)

    def _frames(
        self,
        msg: Any,
        k: NDArray[np.int64],
        t: FloatArray,
        phys: dict[str, FloatArray],
        flag_of: dict[str, str],
    ) -> list[ScheduledFrame]:
        raw: dict[str, NDArray[Any]] = {}
        stored: dict[str, FloatArray] = {"t_s": t}
        for name, values in phys.items():
            sig = msg.get_signal_by_name(name)
            raw[name], clipped = quantise(sig, values)
            raw[flag_of[name]] = clipped.astype(np.int64)
            lo, hi = sig.minimum, sig.maximum
            stored[name] = np.clip(values, lo, hi) if lo is not None else values
            stored[flag_of[name]] = clipped.astype(float)
        start = int(self._rng.integers(0, 256))
        counter = (start + np.arange(len(k))) % 256
        raw["counter"] = counter
        stored["counter"] = counter.astype(float)
        self.sensor_values[msg.name] = stored
        data = pack_frames(msg, raw, len(k))
        return [
            ScheduledFrame(float(tt), msg.frame_id, d, msg.name)
            for tt, d in zip(t, data, strict=True)
        ]

    def _status_frames(self) -> list[ScheduledFrame]:
        msg = self.db.get_message_by_name("RIG_STATUS")
        rate = _rates(self.db).get("RIG_STATUS", 50.0)
        _, t = self._grid(rate)
        start = int(self._rng.integers(0, 256))
        out = []
        stored: dict[str, list[float]] = {}
        for j, tt in enumerate(t):
            holding = int(tt < 0.0)
            values = {
                "magnet_left": holding,
                "magnet_right": holding,
                "test_state": self.test.state_before_release if holding else TEST_STATE_RELEASED,
                "mass_left_kg": self.test.mass_left_kg,
                "mass_right_kg": self.test.mass_right_kg,
                "test_id": self.config.test_id,
                "counter": (start + j) % 256,
                "arm_length_m": round(self.plant.arm_length_m / 0.005) * 0.005,
            }
            for key, v in values.items():
                stored.setdefault(key, []).append(float(v))
            data = msg.encode(values, strict=True)
            out.append(ScheduledFrame(float(tt), msg.frame_id, bytes(data), msg.name))
        self.sensor_values[msg.name] = {k: np.array(v) for k, v in stored.items()} | {"t_s": t}
        return out

    def _inject(self, frames: list[ScheduledFrame]) -> list[ScheduledFrame]:
        c = self.config
        frames, faults = inject_faults(
            frames, c.faults, c.post_s, self.db, self._rng,
            drop_frames=c.drop_frames, unknown_frames=c.unknown_burst_frames,
            counter_jump=c.counter_jump,
        )  # fmt: skip
        self._faults = tuple(faults)
        return frames

    def ground_truth(self, report: EmulatorReport | None = None) -> EmulatorTruth:
        """The hidden truth of this test (plan computed if needed); with the run's ``report``
        also the epoch times of the status edge and of the true drop."""
        _ = self.schedule
        c = self.config
        lead = c.sensor.status_lead_s
        release_ns = drop_ns = None
        if report is not None:
            release_ns = report.release_t_ns
            drop_ns = release_ns + round(lead / c.rate_scale * 1e9)
        return EmulatorTruth(
            experiment=c.experiment,
            seed=c.seed,
            plant=plant_truth(self.plant, self.test, c.post_s),
            gauges=self._gauges,
            accel_noise_m_per_s2=c.sensor.accel_noise_m_per_s2,
            accel_delay_s=self._accel_delay_s,
            status_edge_t_s=0.0,
            drop_t_s=lead,
            release_t_ns=release_ns,
            drop_t_ns=drop_ns,
        )

    # -- streaming ------------------------------------------------------------------------
    def run(self) -> EmulatorReport:
        """Stream the whole test in real time (blocking) and return the ground truth."""
        plan = self.schedule
        c = self.config
        if self.bus is None:
            raise ConfigError("emulator: no bus to send on")
        if not plan:
            raise ConfigError("emulator: empty schedule")
        t_first = plan[0].t_s
        epoch0_ns = time.time_ns()
        perf0 = time.perf_counter()
        start = perf0 + 0.005
        sent: list[SentFrame] = []
        errors = np.empty(len(plan))
        scale = 1.0 / c.rate_scale
        old_policy = enter_realtime() if c.realtime else None
        try:
            completed = self._stream(plan, start, scale, t_first, epoch0_ns, perf0, sent, errors)
        finally:
            if old_policy is not None:
                leave_realtime(old_policy)
        err = errors[: len(sent)] if sent else np.zeros(1)
        to_ns = lambda ts: epoch0_ns + round((start + (ts - t_first) * scale - perf0) * 1e9)  # noqa: E731
        return EmulatorReport(
            config=c,
            start_t_ns=to_ns(t_first),
            release_t_ns=to_ns(0.0),
            end_t_ns=to_ns(plan[-1].t_s),
            frames=tuple(sent),
            faults=self.faults,
            send_error_p50_s=float(np.percentile(err, 50)),
            send_error_p99_s=float(np.percentile(err, 99)),
            send_error_max_s=float(np.max(err)),
            completed=completed,
            realtime=old_policy is not None,
        )

    def _stream(
        self,
        plan: tuple[ScheduledFrame, ...],
        start: float,
        scale: float,
        t_first: float,
        epoch0_ns: int,
        perf0: float,
        sent: list[SentFrame],
        errors: FloatArray,
    ) -> bool:
        """Send the plan on absolute times; returns False when stopped early."""
        c = self.config
        for i, fr in enumerate(plan):
            due = start + (fr.t_s - t_first) * scale
            while True:
                now = time.perf_counter()
                if now >= due:
                    break
                if self._stop.is_set():
                    break
                time.sleep(min(due - now, 0.05))
            if self._stop.is_set():
                return False
            # Stamped with the node's scheduled wire time: a virtual bus opened with
            # preserve_timestamps=True then delivers what a receiver's hardware clock would
            # show even when this thread is held up by the GIL; socketcan ignores the stamp.
            msg = can.Message(
                timestamp=(epoch0_ns + (due - perf0) * 1e9) * 1e-9,
                arbitration_id=fr.arbitration_id,
                data=fr.data,
                is_extended_id=False,
                dlc=len(fr.data),
                channel=c.channel or None,
            )
            now = time.perf_counter()
            self._send(msg)
            errors[i] = now - due
            sent.append(SentFrame(fr, epoch0_ns + round((now - perf0) * 1e9), now - due))
        return True

    def _send(self, msg: can.Message) -> None:
        assert self.bus is not None
        for attempt in range(50):
            try:
                self.bus.send(msg)
                return
            except can.CanOperationError as exc:  # tx queue full (ENOBUFS): back off briefly
                if attempt == 49:
                    raise BusError(f"emulator: send of 0x{msg.arbitration_id:03X} failed: {exc}")\
                        from exc
                time.sleep(0.0005)
            except can.CanError as exc:
                raise BusError(f"emulator: send of 0x{msg.arbitration_id:03X} failed: {exc}") \
                    from exc

    def start(self) -> None:
        """Stream in a background thread; collect the report with :meth:`wait`."""
        _ = self.schedule  # compute the plan before the clock starts
        if self._thread is not None:
            raise ConfigError("emulator already started")

        def target() -> None:
            try:
                self._report = self.run()
            except BaseException as exc:  # re-raised in wait()
                self._error = exc

        self._thread = threading.Thread(target=target, name="rig-emulator", daemon=True)
        self._thread.start()

    def wait(self, timeout: float | None = None) -> EmulatorReport:
        if self._thread is None:
            raise ConfigError("emulator not started")
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise BusError(f"emulator still running after {timeout} s")
        if self._error is not None:
            raise self._error
        assert self._report is not None
        return self._report

