"""Frame -> physical samples: a thin layer over cantools with counter tracking and sample timing.

The hot path is :meth:`Codec.decode`, called once per received frame. cantools' own
``Message.decode`` (bitstruct in C, ``decode_choices=False``) costs about 2.5 µs per rig frame,
so the codec calls it directly from a per-id table built once; everything else here is a few
integer operations per frame.

Sample timing
-------------
A sensor node samples at a nominal rate and stamps each frame with an 8-bit rolling counter.
The receive time of a frame is the sample time plus a bus/host latency that is never negative
and jitters. The codec numbers samples with an unwrapped sequence ``n`` and estimates the
latency-free offset ``t_rx - n * T`` with a *minimum-delay anchor*: the running minimum of that
offset, allowed to creep upwards by ``drift_ppm`` so a node clock slightly slower than nominal
is followed. Jitter only ever raises the offset of one frame, so it does not bend the time axis.
After a gap whose frame timestamps say more time passed than the counter accounts for (node
reset, lost wraps), the anchor is re-taken from the current frame; if that frame was late, the
next prompt frame pulls the anchor back down.

Counter anomalies
-----------------
Each counter step other than +1 is judged against the time elapsed (from the anchor and from
the previous frame) and counted as exactly one kind (:data:`COUNTER_KINDS`; the ``gap`` event's
fields say which, see :func:`counter_kind`):

``dropped``
    the counter skipped forward and the elapsed time agrees with the skip (a frame is never
    received before it was sampled, so a skip the time cannot cover is no loss).
``duplicated``
    the counter did not advance.
``reordered``
    a step back by less than half the modulo, after which the stream carries on from where it
    was: a late frame. Whether it is that or a reset is decided on the next frame, so its event
    comes one frame late; the frame's sample is timed as a late one (its own counter slot).
``counter_resets``
    a jump the elapsed time does not explain (node reboot to 0, a counter glitch), or a step
    back after which the stream carries on from the new value. Nothing is counted as dropped
    and the time axis carries on from the frame times.
``time_gaps``
    no frame for longer than one counter wrap (``COUNTER_MODULO - 2`` periods), so the counter
    alone cannot count what is missing. The event has the gap's ``start_ns``/``end_ns``, the
    samples missing by the time (``missing``) and ``dropped``: the frames lost on the way when
    the counter agrees with the time modulo the wraps (the sender kept counting), else the
    counter's own skip (a silent sender that resumes at +1 lost nothing: 0).

A silence shorter than one wrap that the counter does not account for cannot be told from a
late burst (host stall) at the frame after it; it is taken as late delivery (no event).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daq.batchcodec import counter_reader
from daq.dbcload import _message_rate_hz, load_dbc
from daq.errors import ConfigError
from daq.schema import DEFAULT_DBC

__all__ = ["COUNTER_KINDS", "Codec", "CodecEvent", "CodecStats", "DecodedSample",
           "MessageInfo", "counter_kind", "load_dbc", "parse_sample_rates"]

COUNTER_MODULO = 256
#: the counter anomaly kinds, in the order ``info`` and the recorder summary report them
COUNTER_KINDS = ("dropped", "duplicated", "reordered", "counter_resets", "time_gaps")
#: at most one unknown-id / bad-length event per id per this many ns (all are counted)
EVENT_HOLDOFF_NS = 1_000_000_000
#: samples per window of the node-rate check, and the mismatch that triggers adoption
RATE_WINDOW = 64
RATE_WINDOWS = 5
RATE_TOLERANCE = 0.02


@dataclass(frozen=True, slots=True)
class DecodedSample:
    """One decoded frame: physical values of one DBC message at one sample time."""

    message: str
    t_ns: int
    rx_t_ns: int
    counter: int | None
    values: dict[str, float]


@dataclass(frozen=True, slots=True)
class CodecEvent:
    """Something the codec noticed; maps 1:1 onto the ``/events`` schema."""

    t_ns: int
    kind: str
    source: str
    detail: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class MessageInfo:
    """What the recorder needs about one DBC message."""

    name: str
    frame_id: int
    is_extended: bool
    length: int
    sample_rate_hz: float | None
    units: dict[str, str]
    counter_signal: str | None


@dataclass
class _Track:
    """Counter and timing state of one message (mutable, private)."""

    info: MessageInfo
    period_ns: float | None
    wrap_check_ns: float = float("inf")
    win_min: float = float("inf")
    win_mins: list[float] = field(default_factory=list)
    win_count: int = 0
    rate_notes: int = 0
    last_counter: int = -1
    last_rx_ns: int = 0
    n: int = 0
    base_rx_ns: int = 0
    offset_ns: float = 0.0
    frames: int = 0
    dropped: int = 0
    gaps: int = 0
    repeats: int = 0
    reordered: int = 0
    resets: int = 0
    time_gaps: int = 0
    #: a step back not yet judged: (counter, rx_t_ns), resolved by the next frame
    pending: tuple[int, int] | None = None
    #: set by Codec.decode_lazily: reads only the counter (the values come later, batched)
    lazy: Any = None


@dataclass(frozen=True)
class CodecStats:
    """Counts since the codec was created."""

    frames: dict[str, int]
    dropped: dict[str, int]
    gaps: dict[str, int]
    repeats: dict[str, int]
    unknown_ids: dict[int, int]
    bad_lengths: dict[int, int]
    rates_hz: dict[str, float | None]
    reordered: dict[str, int] = field(default_factory=dict)
    counter_resets: dict[str, int] = field(default_factory=dict)
    time_gaps: dict[str, int] = field(default_factory=dict)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    @property
    def counters(self) -> dict[str, dict[str, int]]:
        """Kind (:data:`COUNTER_KINDS`) -> message -> count, non-zero entries only; ``dropped``
        counts frames, the others events."""
        by = {"dropped": self.dropped, "duplicated": self.repeats, "reordered": self.reordered,
              "counter_resets": self.counter_resets, "time_gaps": self.time_gaps}
        return {k: {m: n for m, n in by[k].items() if n} for k in COUNTER_KINDS
                if any(by[k].values())}

    @property
    def unknown_total(self) -> int:
        return sum(self.unknown_ids.values())

    @property
    def bad_length_total(self) -> int:
        return sum(self.bad_lengths.values())


class Codec:
    """Decode rig frames with cantools; track counters and sample times per message.

    Parameters
    ----------
    dbc : path of the DBC (loaded strict).
    sample_rates_hz : override of the nominal node rate per message name, e.g.
        ``{"STRAIN": 200.0}`` when the emulator runs slower than the DBC says.
    counter_signal : name of the rolling-counter signal in each message.
    drift_ppm : how fast the timing anchor may follow a node clock slower than nominal.
    """

    def __init__(
        self,
        dbc: str | Path = DEFAULT_DBC,
        *,
        sample_rates_hz: Mapping[str, float] | None = None,
        counter_signal: str = "counter",
        drift_ppm: float = 100.0,
    ) -> None:
        self.dbc_path = Path(dbc)
        self.db = load_dbc(self.dbc_path)
        rates = dict(sample_rates_hz or {})
        names = {m.name for m in self.db.messages}
        for name, hz in rates.items():
            if name not in names:
                raise ConfigError(f"sample rate override for {name!r}: no such message in "
                                  f"{self.dbc_path}")
            if not hz > 0:
                raise ConfigError(f"sample rate override for {name!r} must be > 0, got {hz}")
        self._drift = drift_ppm * 1e-6
        self._by_key: dict[tuple[int, bool], tuple[Any, _Track]] = {}
        self.messages: dict[str, MessageInfo] = {}
        for msg in self.db.messages:
            units = {s.name: s.unit or "" for s in msg.signals}
            rate = rates.get(msg.name, _message_rate_hz(msg))
            info = MessageInfo(
                name=msg.name,
                frame_id=msg.frame_id,
                is_extended=bool(msg.is_extended_frame),
                length=msg.length,
                sample_rate_hz=rate,
                units=units,
                counter_signal=counter_signal if counter_signal in units else None,
            )
            self.messages[msg.name] = info
            period = 1e9 / rate if rate else None
            track = _Track(info=info, period_ns=period,
                           wrap_check_ns=(COUNTER_MODULO - 2) * period if period
                           else float("inf"))
            self._by_key[(msg.frame_id, info.is_extended)] = (msg, track)
        self._unknown: dict[int, int] = {}
        self._bad_len: dict[int, int] = {}
        self._last_note: dict[tuple[str, int], int] = {}

    # ----------------------------------------------------------------- hot path
    def decode_lazily(self, names: Iterable[str]) -> None:
        """``decode(..., full=False)`` of these messages reads only the counter signal
        (no cantools): for a recorder that decodes the values of many frames at once
        (:mod:`daq.batchcodec`). Messages it cannot read that way are decoded fully."""
        wanted = set(names)
        for msg, track in self._by_key.values():
            if msg.name in wanted:
                track.lazy = counter_reader(msg, track.info.counter_signal)

    def decode(
        self, frame_id: int, data: bytes, rx_t_ns: int, is_extended: bool = False,
        full: bool = True,
    ) -> tuple[DecodedSample | None, tuple[CodecEvent, ...]]:
        """Decode one frame.

        Returns ``(sample, events)``: the sample is ``None`` for an unknown id or a wrong length
        (both counted; the caller keeps the raw frame); the events (usually none) report a
        counter anomaly (see the module doc; a step back is reported with the next frame), a
        rate note, an unknown id or a bad length (the last two rate-limited per id).
        """
        entry = self._by_key.get((frame_id, is_extended))
        if entry is None:
            self._unknown[frame_id] = self._unknown.get(frame_id, 0) + 1
            return None, _one(self._note("unknown_id", frame_id, rx_t_ns, len(data),
                                         self._unknown))
        msg, track = entry
        if len(data) != track.info.length:
            self._bad_len[frame_id] = self._bad_len.get(frame_id, 0) + 1
            return None, _one(self._note("bad_length", frame_id, rx_t_ns, len(data),
                                         self._bad_len, track.info))
        try:
            values = msg.decode(data, decode_choices=False) if full or track.lazy is None \
                else track.lazy(data)
        except Exception:  # cantools DecodeError for a payload the DBC cannot represent
            self._bad_len[frame_id] = self._bad_len.get(frame_id, 0) + 1
            return None, _one(self._note("bad_length", frame_id, rx_t_ns, len(data),
                                         self._bad_len, track.info))
        track.frames += 1
        cname = track.info.counter_signal
        if cname is None:
            return DecodedSample(track.info.name, rx_t_ns, rx_t_ns, None, values), ()
        counter = int(values[cname])
        events: tuple[CodecEvent, ...] = ()
        event = None
        period = track.period_ns
        slot: int | None = None  # sample slot when not the sequence's (a late frame)
        if track.pending is not None:
            events = _one(self._resolve_pending(track, counter, rx_t_ns))
        if track.last_counter < 0:
            track.n = 0
            track.base_rx_ns = rx_t_ns
            track.offset_ns = 0.0
        else:
            step = (counter - track.last_counter) % COUNTER_MODULO
            if step != 1 or period is None:
                event, slot = self._counter_step(track, counter, step, rx_t_ns)
            else:
                track.n += 1
                # a +1 step can hide whole wraps: only the frame times can tell
                if (rx_t_ns - track.last_rx_ns > track.wrap_check_ns
                        and (rx_t_ns - track.base_rx_ns) - track.n * period - track.offset_ns
                        > track.wrap_check_ns):
                    track.n -= 1
                    event, slot = self._counter_step(track, counter, step, rx_t_ns)
        if event is not None:
            events = (*events, event)
        if slot is None:
            track.last_counter = counter
            track.last_rx_ns = rx_t_ns
        if period is None:
            return DecodedSample(track.info.name, rx_t_ns, rx_t_ns, counter, values), events
        if slot is not None:  # a step back: timed as a late frame, the anchor untouched
            t_ns = track.base_rx_ns + round(track.offset_ns + slot * period)
            return DecodedSample(track.info.name, t_ns, rx_t_ns, counter, values), events
        nominal = track.n * period
        # minimum-delay anchor with a slow upward creep (see module docstring)
        cand = (rx_t_ns - track.base_rx_ns) - nominal
        off = track.offset_ns + self._drift * period
        if cand < off:
            off = cand
        track.offset_ns = off
        t_ns = track.base_rx_ns + round(off + nominal)
        if cand < track.win_min:
            track.win_min = cand
        track.win_count += 1
        if track.win_count >= RATE_WINDOW and not events:
            events = _one(self._check_rate(track, rx_t_ns))
        return DecodedSample(track.info.name, t_ns, rx_t_ns, counter, values), events

    def finish(self) -> list[CodecEvent]:
        """Events still undecided at the end of the stream (a step back on the last frame:
        reordered); call once before closing the recording."""
        out = []
        for _, track in self._by_key.values():
            if track.pending is not None:
                out.append(self._reordered(track))
        return out

    def _check_rate(self, track: _Track, rx_t_ns: int) -> CodecEvent | None:
        """Adopt the node's real rate when it is off the nominal one by more than 2 %.

        The per-window minimum of ``t_rx - n*T`` must move the same way, by similar amounts,
        over ``RATE_WINDOWS`` consecutive windows (more samples than one counter wrap): jitter
        cannot do that, and neither can a late burst after a stall, which only raises the
        delay for a while and then falls back.
        """
        period = track.period_ns
        assert period is not None
        mins = track.win_mins
        mins.append(track.win_min)
        track.win_min, track.win_count = float("inf"), 0
        if len(mins) <= RATE_WINDOWS:
            return None
        del mins[: len(mins) - RATE_WINDOWS - 1]
        steps = [b - a for a, b in itertools.pairwise(mins)]
        lo, hi = min(steps), max(steps)
        limit = RATE_TOLERANCE * RATE_WINDOW * period
        same_way = lo > limit or hi < -limit
        if not same_way or abs(hi) > 1.5 * abs(lo) or abs(lo) > 1.5 * abs(hi):
            return None
        rel = sum(steps) / len(steps) / RATE_WINDOW / period
        new_period = period * (1 + rel)
        name = track.info.name
        nominal_hz = 1e9 / period
        measured_hz = 1e9 / new_period
        track.period_ns = new_period
        track.wrap_check_ns = (COUNTER_MODULO - 2) * new_period
        # re-anchor on this frame under the new rate; the min-delay anchor refines it
        track.base_rx_ns = rx_t_ns
        track.n = 0
        track.offset_ns = 0.0
        mins.clear()
        track.rate_notes += 1
        return CodecEvent(
            rx_t_ns, "note", name,
            f"{name}: frames arrive at {measured_hz:.1f} Hz, not {nominal_hz:.1f} Hz; using the "
            f"measured rate (set it with --sample-rate {name}={measured_hz:.0f})",
            {"nominal_hz": nominal_hz, "measured_hz": measured_hz},
        )

    # ----------------------------------------------------------------- slow paths
    def _counter_step(
        self, track: _Track, counter: int, step: int, rx_t_ns: int
    ) -> tuple[CodecEvent | None, int | None]:
        """Resolve a counter step other than +1 (see the module doc): the event to record, if
        any, and the sample slot of a step back (held pending, the sequence not advanced)."""
        period = track.period_ns
        prev = track.last_counter
        if period is None:
            # no rate known: trust the counter modulo one wrap
            if step == 0:
                return _repeated(track, counter, rx_t_ns), None
            track.n += step
            return self._dropped(track, prev, counter, step - 1, rx_t_ns), None
        # Whole counter wraps hidden in a gap, from two bounds that must agree: a frame is
        # never received before it was sampled, so its delay over the anchor (the minimum
        # delay seen) is >= -tol; and the time since the previous frame must cover them.
        # A late burst after a host stall shorter than one wrap (128 ms at 2 kHz) or a node
        # slower than nominal is thus never taken for 256 lost frames.
        tol = 2 * period
        wrap = COUNTER_MODULO * period
        silence_ns = rx_t_ns - track.last_rx_ns
        excess = (rx_t_ns - track.base_rx_ns) - (track.n + step) * period - track.offset_ns
        since = silence_ns - step * period
        wraps = max(0, int((min(excess, since) + tol) // wrap))
        if silence_ns > track.wrap_check_ns:
            return self._time_gap(track, prev, counter, step, wraps, excess, rx_t_ns), None
        if step == 0:
            return _repeated(track, counter, rx_t_ns), None
        if excess < -tol:
            # the counter ran ahead of the time: no loss. A step back by less than half the
            # modulo waits for the next frame (late frame or reset?); a jump is a reset.
            if step > COUNTER_MODULO // 2:
                track.pending = (counter, rx_t_ns)
                return None, track.n - (COUNTER_MODULO - step)
            return self._reset(track, prev, counter, rx_t_ns), None
        track.n += step
        # the frame times say the counter under-counts (late frame, node slower than
        # nominal): re-anchor; if the frame was merely late, the next prompt frame pulls it back
        if excess > tol:
            track.offset_ns += excess
        return self._dropped(track, prev, counter, step - 1, rx_t_ns), None

    def _dropped(self, track: _Track, prev: int, counter: int, lost: int,
                 rx_t_ns: int) -> CodecEvent | None:
        if lost <= 0:
            return None
        name = track.info.name
        track.dropped += lost
        track.gaps += 1
        return CodecEvent(
            rx_t_ns, "gap", name,
            f"{name}: {lost} frame(s) dropped (counter {prev} -> {counter})",
            {"dropped": lost, "from_counter": prev, "to_counter": counter},
        )

    def _time_gap(self, track: _Track, prev: int, counter: int, step: int, wraps: int,
                  excess: float, rx_t_ns: int) -> CodecEvent:
        """No frame for longer than one wrap: the time counts what is missing; the counter
        counts drops only where it agrees with the time (the sender kept counting)."""
        period = track.period_ns
        assert period is not None
        name = track.info.name
        start_ns, silence_ns = track.last_rx_ns, rx_t_ns - track.last_rx_ns
        missing = max(0, round(silence_ns / period) - 1)
        residual = excess - wraps * COUNTER_MODULO * period
        if abs(residual) <= 2 * period and step + COUNTER_MODULO * wraps > 0:
            total = step + COUNTER_MODULO * wraps
            lost = total - 1
            why = f"counter agrees: {lost} frame(s) lost on the way"
        else:  # the sender was silent (or restarted): re-anchor on this frame's time
            total = max(1, round(silence_ns / period))
            track.offset_ns += excess - (total - step) * period
            lost = step - 1 if 0 < step <= COUNTER_MODULO // 2 else 0
            why = (f"the sender was silent; counter skipped {lost}" if lost
                   else "the sender was silent, nothing lost on the way")
        track.n += total
        track.dropped += lost
        track.time_gaps += 1
        return CodecEvent(
            rx_t_ns, "gap", name,
            f"{name}: no frames for {silence_ns / 1e9:.3f} s, ~{missing} samples missing "
            f"(counter {prev} -> {counter}; {why})",
            {"reason": "time gap", "start_ns": start_ns, "end_ns": rx_t_ns,
             "duration_s": silence_ns / 1e9, "missing": missing, "dropped": lost,
             "from_counter": prev, "to_counter": counter},
        )

    def _reset(self, track: _Track, prev: int, counter: int, rx_t_ns: int) -> CodecEvent:
        """A counter jump the time does not explain: the slot comes from the frame time."""
        period = track.period_ns
        assert period is not None
        elapsed = (rx_t_ns - track.base_rx_ns) - track.n * period - track.offset_ns
        track.n += max(1, round(elapsed / period))
        track.resets += 1
        name = track.info.name
        return CodecEvent(
            rx_t_ns, "gap", name,
            f"{name}: counter reset {prev} -> {counter} (the time elapsed does not explain "
            f"the jump; nothing counted as dropped)",
            {"reason": "counter reset", "dropped": 0, "from_counter": prev,
             "to_counter": counter},
        )

    def _resolve_pending(self, track: _Track, counter: int, rx_t_ns: int) -> CodecEvent:
        """The frame after a step back says what it was: a reset when this one carries on
        from the stepped-back counter and not from the sequence, else a late (reordered)
        frame."""
        assert track.pending is not None and track.period_ns is not None
        p_counter, p_rx = track.pending
        period = track.period_ns
        tol = 2 * period
        from_p = (counter - p_counter) % COUNTER_MODULO
        from_seq = (counter - track.last_counter) % COUNTER_MODULO
        fits_p = 0 < from_p <= COUNTER_MODULO // 2 and from_p * period <= rx_t_ns - p_rx + tol
        fits_seq = (0 < from_seq <= COUNTER_MODULO // 2
                    and from_seq * period <= rx_t_ns - track.last_rx_ns + tol)
        if not fits_p or fits_seq:
            return self._reordered(track)
        track.pending = None
        ev = self._reset(track, track.last_counter, p_counter, p_rx)
        track.last_counter, track.last_rx_ns = p_counter, p_rx
        return ev

    def _reordered(self, track: _Track) -> CodecEvent:
        assert track.pending is not None
        p_counter, p_rx = track.pending
        track.pending = None
        track.reordered += 1
        name = track.info.name
        back = (track.last_counter - p_counter) % COUNTER_MODULO
        return CodecEvent(
            p_rx, "gap", name,
            f"{name}: counter {p_counter} arrived after {track.last_counter} (reordered, "
            f"{back} back; not dropped)",
            {"reordered": True, "dropped": 0, "counter": p_counter,
             "after_counter": track.last_counter},
        )

    def _note(
        self, kind: str, frame_id: int, t_ns: int, length: int, counts: dict[int, int],
        info: MessageInfo | None = None,
    ) -> CodecEvent | None:
        key = (kind, frame_id)
        last = self._last_note.get(key)
        if last is not None and t_ns - last < EVENT_HOLDOFF_NS:
            return None
        self._last_note[key] = t_ns
        if info is None:
            detail = f"unknown id 0x{frame_id:X} (length {length})"
            source = f"0x{frame_id:X}"
        else:
            detail = f"{info.name}: length {length}, DBC says {info.length}"
            source = info.name
        return CodecEvent(t_ns, kind, source, detail,
                          {"id": frame_id, "length": length, "count": counts[frame_id]})

    # ----------------------------------------------------------------- queries
    def message_for_id(self, frame_id: int, is_extended: bool = False) -> MessageInfo | None:
        entry = self._by_key.get((frame_id, is_extended))
        return entry[1].info if entry else None

    def stats(self) -> CodecStats:
        tracks = [t for _, t in self._by_key.values()]
        return CodecStats(
            frames={t.info.name: t.frames for t in tracks},
            dropped={t.info.name: t.dropped for t in tracks},
            gaps={t.info.name: t.gaps for t in tracks},
            repeats={t.info.name: t.repeats for t in tracks},
            unknown_ids=dict(self._unknown),
            bad_lengths=dict(self._bad_len),
            rates_hz={t.info.name: 1e9 / t.period_ns if t.period_ns else None for t in tracks},
            reordered={t.info.name: t.reordered for t in tracks},
            counter_resets={t.info.name: t.resets for t in tracks},
            time_gaps={t.info.name: t.time_gaps for t in tracks},
        )


def parse_sample_rates(items: list[str] | None) -> dict[str, float]:
    """Parse ``["STRAIN=200", "ACCEL=200"]`` into a rate override mapping."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        try:
            hz = float(value)
        except ValueError:
            hz = float("nan")
        if not sep or not name or not 0 < hz <= 1e6:
            raise ConfigError(f"--sample-rate {item!r}: expected MESSAGE=HZ with HZ in (0, 1e6]")
        out[name.strip()] = hz
    return out


def counter_kind(kind: str, data: Mapping[str, Any]) -> str | None:
    """Which of :data:`COUNTER_KINDS` a ``gap`` event counts towards (None: not a codec
    counter event, e.g. a chunk ``rigtwin recover`` skipped)."""
    if kind != "gap" or data.get("reason") == "lost chunk":
        return None
    if data.get("reason") == "time gap":
        return "time_gaps"
    if data.get("reason") == "counter reset":
        return "counter_resets"
    if data.get("reordered"):
        return "reordered"
    if data.get("repeated"):
        return "duplicated"
    return "dropped" if isinstance(data.get("dropped"), int) else None


def _one(ev: CodecEvent | None) -> tuple[CodecEvent, ...]:
    return () if ev is None else (ev,)


def _repeated(track: _Track, counter: int, rx_t_ns: int) -> CodecEvent:
    """A frame whose counter did not advance: flagged, not counted as a drop."""
    track.repeats += 1
    name = track.info.name
    return CodecEvent(rx_t_ns, "gap", name, f"{name}: counter {counter} repeated",
                      {"dropped": 0, "repeated": True, "counter": counter})
