"""One recorded rig test as arrays: the measured side of a twin-versus-rig comparison.

:func:`load_measured` reads an MCAP recording (through :mod:`daq.mcapio`) into a
:class:`MeasuredTest`: one :class:`SignalBlock` per DBC message (sample times and signal arrays,
sorted by time), the recorder's events, the test metadata, the masses and arm length of the test
and the release instant.

The release instant is refined from the 2 kHz data (:mod:`twin.analysis.release`); the
estimates and the raw status-edge time are kept (:attr:`MeasuredTest.release_estimates_ns`,
:attr:`MeasuredTest.release_raw_t_ns`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.codec import DecodedSample
from daq.errors import DaqError, RecordingError
from daq.mcapio import Event
from daq.readers import open_source
from daq.source import DataGap, SignalColumns, data_gaps, sample_table
from twin.analysis.release import (
    KNOCK_GROUP_S,
    STRAIN_SIGNAL_NAMES,
    coarse_release_ns,
    estimate_release,
    knock_times_ns,
)
from twin.analysis.release import accel_onset_ns as accel_onset_ns  # re-exported
from twin.analysis.release import refine_release as refine_release  # re-exported
from twin.analysis.release import strain_departure_ns as strain_departure_ns  # re-exported
from twin.analysis.retime import retime_ns
from twin.analysis.rigfile import (
    ACCEL_MESSAGE,
    MEASUREMENTS,
    STATUS_MESSAGE,
    STRAIN_MESSAGE,
    RigDescription,
    cached_dbc,
    shipped_rig,
)
from twin.analysis.testrun import TEST_STATE_ROCKING
from twin.analysis.testsheet import TestFacts
from twin.errors import MeasurementError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

TEST_METADATA = "rigtwin.test"
# STATUS_MESSAGE, STRAIN_MESSAGE, ACCEL_MESSAGE (imported above) name the canonical layout the
# blocks are in whatever the rig's DBC (twin.analysis.rigfile); other modules import them here
MAGNET_SIGNALS: tuple[str, ...] = ("magnet_left", "magnet_right")


@dataclass(frozen=True)
class SignalBlock:
    """All samples of one DBC message, sorted by sample time.

    Attributes
    ----------
    message : DBC message name (``STRAIN``, ``ACCEL``, ``RIG_STATUS``)
    t_ns : (n,) int64 sample times as recorded
    values : signal name -> (n,) float64 (NaN where a sample lacked the signal)
    """

    message: str
    t_ns: IntArray
    values: dict[str, FloatArray]
    #: signal -> (lowest, highest) value its DBC raw range can carry; a sample there is clipped
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)

    def clipped(self, name: str) -> NDArray[np.bool_]:
        """(n,) True where the signal sits at the end of its DBC raw range (the amplifier or
        the 16-bit field saturated): the true value is beyond it, unknown."""
        v = self.signal(name)
        lim = self.limits.get(name)
        if lim is None:
            return np.zeros(v.shape, dtype=bool)
        return np.asarray((v <= lim[0]) | (v >= lim[1]), dtype=bool)

    def unclipped(self, name: str) -> FloatArray:
        """The signal with its clipped samples NaN (what calibration, fits and NRMSE use)."""
        v = self.signal(name)
        return np.where(self.clipped(name), np.nan, v) if name in self.limits else v

    def signal(self, name: str) -> FloatArray:
        """Values of one signal, shape (n,)."""
        try:
            return self.values[name]
        except KeyError:
            raise MeasurementError(
                f"message {self.message} has no signal {name!r} "
                f"(has: {', '.join(sorted(self.values))})"
            ) from None


@dataclass(frozen=True)
class MeasuredTest:
    """One recorded test (see module doc for the release time).

    Attributes
    ----------
    source : recording path
    test_id, experiment : from the test metadata (experiment guessed from RIG_STATUS if absent)
    trigger_t_ns : the recorder's first trigger, or None
    release_t_ns : release instant refined from the 2 kHz data
    masses_kg : (left, right) released masses, from the last RIG_STATUS before the release
        (fallback: metadata)
    arm_length_m : load arm from RIG_STATUS (fallback metadata; NaN when neither has it)
    blocks : message name -> SignalBlock
    events : the recording's /events, in file order
    metadata : the test metadata record (``rigtwin.test``); other records as ``record/key``
    release_raw_t_ns : the status-edge release time the recorder marked
    release_method : which estimate ``release_t_ns`` is (``bar accelerometer onset``,
        ``strain departure`` or ``status edge``)
    release_estimates_ns : every estimate that was found, by method
    release_uncertainty_ns : half-width of the interval the release lies in
        (:class:`twin.analysis.release.ReleaseEstimate`)
    """

    source: str
    test_id: str
    experiment: str
    trigger_t_ns: int | None
    release_t_ns: int
    masses_kg: tuple[float, float]
    arm_length_m: float
    blocks: dict[str, SignalBlock]
    events: tuple[Event, ...]
    metadata: dict[str, str]
    release_raw_t_ns: int = 0
    release_method: str = "status edge"
    release_estimates_ns: dict[str, int] = field(default_factory=dict)
    release_uncertainty_ns: int = 0
    #: lost data (skipped chunks, time gaps, dropped frames) overlapping the samples read
    gaps: tuple[DataGap, ...] = ()
    #: where each figure came from: ``mass_left_kg``, ``mass_right_kg``, ``arm_length_m``,
    #: ``experiment``, ``test_id`` -> RIG_STATUS, metadata, the command line, a test sheet
    #: line or "not given"; ``release`` -> the method; ``rig`` -> the rig file
    provenance: dict[str, str] = field(default_factory=dict)

    def block(self, message: str) -> SignalBlock:
        try:
            return self.blocks[message]
        except KeyError:
            raise MeasurementError(f"{self.source}: recording has no {message} samples") from None

    def t_s(self, message: str) -> FloatArray:
        """Seconds from the release of a message's samples, shape (n,)."""
        return np.asarray((self.block(message).t_ns - self.release_t_ns) * 1e-9, dtype=np.float64)


# -- reading ----------------------------------------------------------------------------------


def _blocks(samples: Iterable[DecodedSample]) -> dict[str, SignalBlock]:
    """Samples into per-message arrays (the per-sample path, :func:`daq.source.sample_table`)."""
    return _table_blocks(sample_table(samples))


def _table_blocks(table: dict[str, SignalColumns]) -> dict[str, SignalBlock]:
    """A source's :meth:`~daq.source.RecordingSource.signal_table` as blocks, signals by name."""
    out: dict[str, SignalBlock] = {}
    for msg, (t_ns, names, vals) in table.items():
        values = {name: np.asarray(vals[i], dtype=np.float64)
                  for i, name in sorted(enumerate(names), key=lambda x: x[1])}
        out[msg] = SignalBlock(msg, np.asarray(t_ns, dtype=np.int64), values)
    return out


def _flat_metadata(records: dict[str, dict[str, str]]) -> dict[str, str]:
    out = dict(records.get(TEST_METADATA, {}))
    for name, rec in records.items():
        if name != TEST_METADATA:
            out.update({f"{name}/{k}": v for k, v in rec.items()})
    return out


def _magnet_edges_ns(status: SignalBlock) -> list[int]:
    """Every time a magnet goes from holding (1) to released (0), sorted."""
    out: list[int] = []
    for name in MAGNET_SIGNALS:
        v = status.values.get(name)
        if v is None:
            continue
        edge = np.flatnonzero((v[:-1] > 0.5) & (v[1:] <= 0.5))
        out.extend(int(t) for t in status.t_ns[edge + 1])
    return sorted(out)


def _magnet_edge_ns(status: SignalBlock) -> int | None:
    """First time a magnet goes from holding (1) to released (0), or None."""
    edges = _magnet_edges_ns(status)
    return edges[0] if edges else None


def _raw_release_ns(path: Path, events: tuple[Event, ...],
                    status: SignalBlock | None) -> tuple[int, int | None]:
    triggers = [e.t_ns for e in events if e.kind == "trigger"]
    trigger = triggers[0] if triggers else None
    releases = [e.t_ns for e in events if e.kind == "release"]
    if releases:
        return min(releases), trigger
    edge = _magnet_edge_ns(status) if status is not None else None
    if edge is not None:
        return edge, trigger
    if trigger is not None:
        return trigger, trigger
    raise MeasurementError(
        f"{path}: no release found (no 'release' or 'trigger' event and no magnet falling "
        f"edge in {STATUS_MESSAGE})"
    )


def _status_before(status: SignalBlock | None, t_ns: int) -> dict[str, float]:
    """Values of the last status sample strictly before ``t_ns`` (empty if none)."""
    if status is None:
        return {}
    k = int(np.searchsorted(status.t_ns, t_ns, side="left")) - 1
    if k < 0:
        return {}
    return {name: float(v[k]) for name, v in status.values.items() if np.isfinite(v[k])}


def _meta_float(meta: dict[str, str], key: str) -> float | None:
    try:
        return float(meta[key])
    except (KeyError, ValueError):
        return None


def _experiment(path: Path, meta: dict[str, str], status: dict[str, float],
                masses: tuple[float, float]) -> str:
    name = meta.get("experiment", "").strip()
    if name:
        return name
    # older recordings without the metadata: what the rig status says about the test
    if status.get("test_state") == TEST_STATE_ROCKING:
        return "rocking"
    if max(masses) > 0:
        return "mass-release-2" if max(masses) >= 12.5 else "mass-release-1"
    raise MeasurementError(f"{path}: cannot tell the experiment (no 'experiment' metadata, "
                           "no masses and no rocking state in RIG_STATUS; replay takes it "
                           "from --experiment or --sheet)")


#: the analysis window read around the recorded release: rocking needs its pre-trigger time
#: (6 s by default) and some rest before it; the comparison windows end 1.4 s after release
ANALYSIS_PRE_S = 10.0
ANALYSIS_POST_S = 10.0


def load_measured(path: str | Path, *, pre_s: float = ANALYSIS_PRE_S,
                  post_s: float = ANALYSIS_POST_S, rig: RigDescription | None = None,
                  facts: TestFacts | None = None,
                  dbc: str | Path | None = None,
                  release_ns: int | None = None,
                  events: tuple[Event, ...] | None = None) -> MeasuredTest:
    """Read a rig recording into a :class:`MeasuredTest`.

    Only the samples from ``pre_s`` before to ``post_s`` after the recorded release are read
    (for MCAP, only the chunks holding them), so memory follows the window, not the file.
    A CAN log (BLF, ASC, candump...) is decoded on the fly with ``dbc`` (default: the rig
    file's DBC, else the shipped one).

    ``rig`` says which recorded signal is which measurement (default: the shipped rig); the
    blocks come out in the canonical layout (:meth:`RigDescription.canonical_blocks`).
    ``facts`` are what the operator gives (masses, arm, experiment, test id): they win over
    the recording. Where each figure came from is in :attr:`MeasuredTest.provenance`. With no
    release event and no magnet edge (a rig without a status message), the release is searched
    in the whole recording: the bar-accelerometer knock, else the strain step
    (:func:`coarse_release_ns`), then refined as usual.

    ``release_ns`` picks one test of a recording holding several (:func:`find_tests`): its
    recorded release instant, instead of the first one; the test id then comes from the last
    RIG_STATUS before it ahead of the file's metadata (which names one test for the file).
    ``events`` are the recording's events when the caller has read them already
    (:attr:`TestWindow.events`): a long recording's events are then read once, not per test.

    Raises
    ------
    MeasurementError
        the file cannot be read (wraps :class:`daq.errors.RecordingError`), has no STRAIN
        samples, or no release can be found.
    """
    p = Path(path)
    rig = rig or shipped_rig()
    facts = facts or TestFacts()
    searched = False
    try:
        with open_source(p, dbc=dbc if dbc is not None else rig.dbc_path) as src:
            events = tuple(src.events()) if events is None else events
            records = src.metadata()
            status = None
            if release_ns is not None:
                raw_ns, searched = int(release_ns), False
                triggers = [e.t_ns for e in events if e.kind == "trigger" and e.t_ns <= raw_ns]
                trigger_ns = triggers[-1] if triggers else None
            elif not any(e.kind in ("release", "trigger") for e in events):
                status = _read(src, rig, STATUS_MESSAGE).get(STATUS_MESSAGE)
            if release_ns is not None:
                pass
            elif _has_release(events, status):
                raw_ns, trigger_ns = _raw_release_ns(p, events, status)
            else:
                if facts.experiment == "rocking":
                    raise MeasurementError(
                        f"{p}: no release event and no magnet edge: the hands-off of a "
                        "rocking test cannot be found in the data")
                raw_ns, trigger_ns = coarse_release_ns(p, _read(src, rig, ACCEL_MESSAGE),
                                                       _read(src, rig, STRAIN_MESSAGE)), None
                searched = True
            lo, hi = raw_ns - round(pre_s * 1e9), raw_ns + round(post_s * 1e9)
            # numpy columns per message (vectorised for format 2), not an object per sample
            raw_blocks = _table_blocks(src.signal_table(start_ns=lo, end_ns=hi))
            timing = _retime(raw_blocks, rig)
            blocks = rig.canonical_blocks(raw_blocks)
            limits = strain_limits(rig, dbc)
    except RecordingError as exc:
        raise MeasurementError(f"{p}: cannot read the recording: {exc}") from exc
    if STRAIN_MESSAGE not in blocks or blocks[STRAIN_MESSAGE].t_ns.size < 16:
        raise MeasurementError(f"{p}: recording has no {STRAIN_MESSAGE} samples (or fewer "
                               "than 16); nothing to compare with the twin")
    missing = [s for s in STRAIN_SIGNAL_NAMES if s not in blocks[STRAIN_MESSAGE].values]
    if missing:
        raise MeasurementError(f"{p}: {STRAIN_MESSAGE} lacks signal(s) {', '.join(missing)}")
    blocks[STRAIN_MESSAGE] = replace(blocks[STRAIN_MESSAGE], limits=limits)
    t_strain = blocks[STRAIN_MESSAGE].t_ns
    gaps = tuple(g for g in data_gaps(events)
                 if g.overlaps(int(t_strain[0]), int(t_strain[-1]) + 1))
    meta = _flat_metadata(records)
    status = blocks.get(STATUS_MESSAGE)
    st = _status_before(status, raw_ns)
    reports_masses = rig.has("mass_left") or rig.has("mass_right")
    none = 0.0 if reports_masses else math.nan  # NaN: the experiment's own default
    prov: dict[str, str] = {}
    masses = (
        _given(prov, "mass_left_kg", facts.mass_left_kg, facts.source_of("mass_left_kg"),
               (st.get("mass_left_kg"), STATUS_MESSAGE),
               (_meta_float(meta, "mass_left_kg"), "metadata"), none),
        _given(prov, "mass_right_kg", facts.mass_right_kg, facts.source_of("mass_right_kg"),
               (st.get("mass_right_kg"), STATUS_MESSAGE),
               (_meta_float(meta, "mass_right_kg"), "metadata"), none),
    )
    arm = _given(prov, "arm_length_m", facts.arm_length_m, facts.source_of("arm_length_m"),
                 (st.get("arm_length_m"), STATUS_MESSAGE),
                 (_meta_float(meta, "arm_length_m"), "metadata"), math.nan)
    if facts.test_id is not None:
        test_id, prov["test_id"] = facts.test_id, facts.source_of("test_id")
    elif release_ns is not None and "test_id" in st:  # one of many: the file's id is not its
        test_id, prov["test_id"] = str(int(st["test_id"])), STATUS_MESSAGE
    elif meta.get("test_id"):
        test_id, prov["test_id"] = meta["test_id"], "metadata"
    elif "test_id" in st:
        test_id, prov["test_id"] = str(int(st["test_id"])), STATUS_MESSAGE
    else:
        test_id, prov["test_id"] = "", "not given"
    if facts.experiment is not None:
        experiment, prov["experiment"] = facts.experiment, facts.source_of("experiment")
    else:
        experiment = _experiment(p, meta, st, masses)
        prov["experiment"] = ("metadata" if meta.get("experiment", "").strip()
                              else f"guessed from {STATUS_MESSAGE}")
    rel = estimate_release(blocks, raw_ns,
                           raw_label="coarse search" if searched else "status edge")
    release_ns, method, estimates = rel.t_ns, rel.method, rel.estimates_ns
    prov["release"] = method + (" (no release event or status edge: searched the whole "
                                "recording)" if searched else "")
    prov["rig"] = rig.origin
    if timing:
        prov["timing"] = timing
    return MeasuredTest(
        source=str(p), test_id=test_id, experiment=experiment, trigger_t_ns=trigger_ns,
        release_t_ns=release_ns, masses_kg=masses, arm_length_m=arm, blocks=blocks,
        events=events, metadata=meta, release_raw_t_ns=raw_ns, release_method=method,
        release_estimates_ns=estimates, release_uncertainty_ns=rel.uncertainty_ns, gaps=gaps,
        provenance=prov,
    )


def strain_limits(rig: RigDescription, dbc: str | Path | None = None
                  ) -> dict[str, tuple[float, float]]:
    """Canonical STRAIN signal -> (lowest, highest) value its DBC signal can encode, in the
    canonical unit (``factor`` applied), half a raw step inside the ends so a saturated sample
    compares as clipped whatever the float rounding. Signals the DBC does not have, or a DBC
    that cannot be read here, give no limits (nothing is marked clipped)."""
    try:
        db = cached_dbc(dbc if dbc is not None else rig.dbc_path)
    except (DaqError, OSError, ValueError):
        return {}
    out: dict[str, tuple[float, float]] = {}
    for key, ref in rig.signals.items():
        if MEASUREMENTS[key].message != STRAIN_MESSAGE:
            continue
        try:
            sig = db.get_message_by_name(ref.message).get_signal_by_name(ref.signal)
        except KeyError:
            continue
        half = 2 ** (sig.length - 1)
        raw = (-half, half - 1) if sig.is_signed else (0, 2 * half - 1)
        scale, offset = float(sig.scale), float(sig.offset)
        ends = sorted(ref.factor * (r * scale + offset) for r in raw)
        step = 0.5 * abs(ref.factor * scale)
        out[MEASUREMENTS[key].signal] = (ends[0] + step, ends[1] - step)
    return out


#: recorded releases closer than this are one test (both magnets, a bouncing contact)
SAME_RELEASE_S = 1.0


@dataclass(frozen=True)
class TestWindow:
    """One test of a recording that holds several (:func:`find_tests`).

    Attributes
    ----------
    index : 1-based, in time order
    release_ns : the recorded release (``load_measured(..., release_ns=)``)
    pre_s, post_s : the window read around it, clipped half-way to the neighbouring releases
    events : every event of the recording (one tuple shared by its tests, read once)
    """

    index: int
    release_ns: int
    pre_s: float
    post_s: float
    events: tuple[Event, ...] = field(default=(), repr=False, compare=False)


def find_tests(path: str | Path, *, rig: RigDescription | None = None,
               dbc: str | Path | None = None, pre_s: float = ANALYSIS_PRE_S,
               post_s: float = ANALYSIS_POST_S) -> tuple[TestWindow, ...]:
    """Every test of a recording (a day of continuous rig logging holds many): each recorded
    ``release`` event, else each magnet falling edge in the status message, else each
    bar-accelerometer knock when there is no status message and no trigger event
    (:func:`twin.analysis.release.knock_times_ns`, a rig without status); releases within
    :data:`SAME_RELEASE_S` of the first of a group are one test. Reads the events, then the
    status or accelerometer messages only. Empty when none is found (:func:`load_measured`
    then searches the data for the one test)."""
    p = Path(path)
    rig = rig or shipped_rig()
    try:
        with open_source(p, dbc=dbc if dbc is not None else rig.dbc_path) as src:
            events = tuple(src.events())
            times = sorted(e.t_ns for e in events if e.kind == "release")
            status = None
            if not times:
                status = _read(src, rig, STATUS_MESSAGE).get(STATUS_MESSAGE)
                times = _magnet_edges_ns(status) if status is not None else []
            no_status = status is None or status.t_ns.size == 0
            if not times and no_status and not any(e.kind == "trigger" for e in events):
                times = _knocks_ns(src, rig)  # a rig without status (a rocking test has one)
    except RecordingError as exc:
        raise MeasurementError(f"{p}: cannot read the recording: {exc}") from exc
    releases: list[int] = []
    for t in times:
        if not releases or t - releases[-1] >= SAME_RELEASE_S * 1e9:
            releases.append(t)
    out = []
    for k, r in enumerate(releases):
        pre = pre_s if k == 0 else min(pre_s, (r - releases[k - 1]) / 2e9)
        post = post_s if k == len(releases) - 1 else min(post_s, (releases[k + 1] - r) / 2e9)
        out.append(TestWindow(k + 1, r, pre, post, events))
    return tuple(out)


#: the bar accelerometers are searched for knocks this much at a time (bounded memory)
KNOCK_SLICE_S = 60.0


def _knocks_ns(src: Any, rig: RigDescription) -> list[int]:
    """Every release knock of the bar accelerometers (:func:`knock_times_ns`), read slice by
    slice; slices overlap by a knock group so that no test is cut in two or counted twice."""
    names = rig.messages(ACCEL_MESSAGE)
    first, last = src.time_range_ns()
    if not names or first is None or last is None:
        return []
    step, over = round(KNOCK_SLICE_S * 1e9), round(KNOCK_GROUP_S * 1e9)
    out: list[int] = []
    lo = first
    while lo <= last:
        table = src.signal_table(names, start_ns=max(first, lo - over), end_ns=lo + step)
        block = rig.canonical_blocks(_table_blocks(table)).get(ACCEL_MESSAGE)
        if block is not None:
            # a knock found in the overlap belongs to the slice before; one after it is new
            out += [t for t in knock_times_ns(block)
                    if t >= lo and (not out or t - out[-1] >= over)]
        lo += step
    return out


def _read(src: Any, rig: RigDescription, canonical: str) -> dict[str, SignalBlock]:
    """Every sample of the messages feeding one canonical message, in the canonical layout."""
    names = rig.messages(canonical)
    if not names:
        return {}
    return rig.canonical_blocks(_table_blocks(src.signal_table(names)))


def _retime(blocks: dict[str, SignalBlock], rig: RigDescription) -> str:
    """Messages with a rate in the rig file and no counter: their receive times replaced by
    sample times (:func:`twin.analysis.retime.retime_ns`), in place; what was done, as text."""
    notes = []
    for name, rate in rig.sample_rates_hz.items():
        b = blocks.get(name)
        if b is None or b.t_ns.size < 2:
            continue
        counter = b.values.get("counter")
        if counter is not None and np.isfinite(counter).any():
            continue  # the codec timed it from its counter
        r = retime_ns(b.t_ns, rate)
        blocks[name] = SignalBlock(name, r.t_ns, b.values)
        notes.append(f"{name} re-timed at {1e9 / r.period_ns:.4f} Hz from receive times "
                     f"({r.missing} samples missing, latency up to "
                     f"{r.max_latency_ns / 1e6:.3f} ms)")
    return "; ".join(notes)


def _has_release(events: tuple[Event, ...], status: SignalBlock | None) -> bool:
    if any(e.kind in ("release", "trigger") for e in events):
        return True
    return status is not None and _magnet_edge_ns(status) is not None


def _given(prov: dict[str, str], key: str, value: float | None, source: str,
           *recorded: tuple[float | None, str] | float) -> float:
    """The operator's value, else the first finite recorded one, else the default (last);
    where it came from goes into ``prov[key]``."""
    if value is not None and math.isfinite(value):
        prov[key] = source
        return float(value)
    for item in recorded:
        if isinstance(item, tuple):
            v, where = item
            if v is not None and math.isfinite(v):
                prov[key] = where
                return float(v)
        else:
            prov[key] = "not given (experiment default)" if math.isnan(item) else \
                f"not given ({item:g})"
            return float(item)
    raise AssertionError("unreachable")  # pragma: no cover


def _first(*values: float | None) -> float:
    for v in values:
        if v is not None and math.isfinite(v):
            return float(v)
    return math.nan


def describe(m: MeasuredTest) -> dict[str, Any]:
    """JSON-ready summary of the measured test's identity and timing."""
    return {
        "source": m.source, "test_id": m.test_id, "experiment": m.experiment,
        "masses_kg": list(m.masses_kg), "arm_length_m": m.arm_length_m,
        "release_t_ns": m.release_t_ns, "release_raw_t_ns": m.release_raw_t_ns,
        "release_method": m.release_method,
        "release_estimates_ns": dict(m.release_estimates_ns),
        "release_uncertainty_ms": m.release_uncertainty_ns / 1e6,
        "provenance": dict(m.provenance),
        "samples": {k: int(b.t_ns.size) for k, b in m.blocks.items()},
        "metadata": json.loads(json.dumps(m.metadata)),
    }
