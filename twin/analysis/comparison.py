"""The metrics of one test as typed records (built by :func:`twin.analysis.metrics.compare`).

The views and the CLI read the attributes; :meth:`Comparison.to_dict` is the JSON form of the
summary (field order is the key order; NaN becomes null) and :meth:`Comparison.from_dict` reads
it back. A number that could not be estimated is NaN; a part that was not computed (a channel
missing from the recording) is absent from its mapping, or None. ``from_dict`` is lenient: a
missing or non-numeric number reads as NaN, a missing list as empty, a missing part as None.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np


def _num(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        return math.nan
    return float(v)


def _opt_num(v: Any) -> float | None:
    return None if v is None else _num(v)


def _nums(v: Any) -> tuple[float, ...]:
    if not isinstance(v, Sequence | np.ndarray) or isinstance(v, str | bytes):
        return ()
    return tuple(_num(x) for x in v)


def _flags(v: Any) -> tuple[bool, ...]:
    if not isinstance(v, Sequence) or isinstance(v, str | bytes):
        return ()
    return tuple(x is True or x is np.True_ for x in v)


def _map(v: Any) -> Mapping[str, Any]:
    return v if isinstance(v, Mapping) else {}


_Part = TypeVar("_Part")


def _part(read: Callable[[Mapping[str, Any]], _Part], v: Any) -> _Part | None:
    """``read(v)`` for a mapping, None for anything else (a part that was not computed)."""
    return read(v) if isinstance(v, Mapping) else None


@dataclass(frozen=True)
class CycleFit:
    """First mode per half cycle and per cycle of one signal (see ``metrics.per_cycle``)."""

    half_cycle_t_s: tuple[float, ...]
    half_cycle_hz: tuple[float, ...]
    half_cycle_in_lash: tuple[bool, ...]
    cycle_t_s: tuple[float, ...]
    cycle_damping_ratio: tuple[float, ...]
    cycle_in_lash: tuple[bool, ...]
    mean_hz: float  # damped, lash-free half cycles
    mean_hz_all: float
    mean_damping_ratio: float  # lash-free cycles
    natural_hz: float
    extrema_t_s: tuple[float, ...]
    extrema_value: tuple[float, ...]
    #: half cycles that are no swing of the mode (a wiggle inside a lash stretch, or outside
    #: the band about the model's mode): excluded from the means like the lash ones
    half_cycle_excluded: tuple[bool, ...] = ()
    #: why ``mean_hz`` / ``mean_damping_ratio`` are not a result (empty: valid); a flagged
    #: figure is physically impossible or has no lash-free cycle behind it
    invalid_reasons: tuple[str, ...] = ()

    @property
    def valid(self) -> bool:
        """The means are a result (no reason against them)."""
        return not self.invalid_reasons

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CycleFit:
        """From ``metrics.per_cycle``'s dict (or the summary's)."""
        return cls(
            half_cycle_t_s=_nums(d.get("half_cycle_t_s")),
            half_cycle_hz=_nums(d.get("half_cycle_hz")),
            half_cycle_in_lash=_flags(d.get("half_cycle_in_lash")),
            cycle_t_s=_nums(d.get("cycle_t_s")),
            cycle_damping_ratio=_nums(d.get("cycle_damping_ratio")),
            cycle_in_lash=_flags(d.get("cycle_in_lash")),
            mean_hz=_num(d.get("mean_hz")),
            mean_hz_all=_num(d.get("mean_hz_all")),
            mean_damping_ratio=_num(d.get("mean_damping_ratio")),
            natural_hz=_num(d.get("natural_hz")),
            extrema_t_s=_nums(d.get("extrema_t_s")),
            extrema_value=_nums(d.get("extrema_value")),
            half_cycle_excluded=_flags(d.get("half_cycle_excluded")),
            invalid_reasons=tuple(str(r) for r in d.get("invalid_reasons") or ()),
        )


@dataclass(frozen=True)
class FirstMode:
    """The first (shuffle) mode: the model's, and measured / simulated per cycle."""

    model_hz: float
    signal: str  # "" when unknown
    lowpass_hz: float
    measured: CycleFit | None
    simulated: CycleFit | None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FirstMode:
        signal = d.get("signal")
        return cls(_num(d.get("model_hz")), signal if isinstance(signal, str) else "",
                   _num(d.get("lowpass_hz")), _part(CycleFit.from_dict, d.get("measured")),
                   _part(CycleFit.from_dict, d.get("simulated")))


@dataclass(frozen=True)
class DecayFit:
    """An axle mode fitted from the extrema of the band-passed twist in ``window_s``."""

    hz: float
    damping_ratio: float
    extrema: float
    note: str | None  # why hz / damping_ratio are NaN; absent from the JSON when None
    window_s: tuple[float, float]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DecayFit:
        """From ``metrics.decay_fit``'s dict with ``window_s`` (and maybe ``note``) added."""
        win = _nums(d.get("window_s"))
        note = d.get("note")
        return cls(_num(d.get("hz")), _num(d.get("damping_ratio")), _num(d.get("extrema")),
                   note if isinstance(note, str) else None,
                   (win[0], win[1]) if len(win) == 2 else (math.nan, math.nan))


@dataclass(frozen=True)
class AxleMode:
    model_hz: float
    measured: DecayFit | None
    simulated: DecayFit | None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AxleMode:
        return cls(_num(d.get("model_hz")), _part(DecayFit.from_dict, d.get("measured")),
                   _part(DecayFit.from_dict, d.get("simulated")))


@dataclass(frozen=True)
class Crossing:
    """A lash crossing: ``kind`` separation or contact, ``side`` the flank (+1 loaded)."""

    t_s: float
    element: str
    kind: str
    side: int


@dataclass(frozen=True)
class LashPassages:
    """Lash passages of one side (measured, simulated) after the release."""

    crossings: tuple[Crossing, ...]
    count: Mapping[str, int]  # element -> crossings
    first_separation_t_s: float | None
    double_sided: bool | None
    pattern: str
    pattern_by_element: Mapping[str, str]
    swings_s: tuple[tuple[float, float, str], ...]  # (start, end, "single" | "double")
    last_double_sided_t_s: float | None
    intervals_s: Mapping[str, tuple[tuple[float, float], ...]]
    count_raw: Mapping[str, int] | None = None  # the solver timeline's every crossing
    #: element -> length of each flat (in-lash) stretch, s: they carry the lash size
    durations_s: Mapping[str, tuple[float, ...]] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LashPassages:
        """From ``metrics.lash_from_signals`` / ``lash_from_timeline``'s dict."""
        crossings = d.get("crossings")
        double = d.get("double_sided")
        raw = d.get("count_raw")
        return cls(
            crossings=tuple(
                Crossing(_num(c.get("t_s")), str(c.get("element", "")), str(c.get("kind", "")),
                         int(c.get("side", 0)))
                for c in (crossings if isinstance(crossings, Sequence) else ())
                if isinstance(c, Mapping)),
            count={str(k): int(v) for k, v in _map(d.get("count")).items()},
            first_separation_t_s=_opt_num(d.get("first_separation_t_s")),
            double_sided=bool(double) if isinstance(double, bool | np.bool_) else None,
            pattern=str(d.get("pattern") or ""),
            pattern_by_element={str(k): str(v) for k, v in
                                _map(d.get("pattern_by_element")).items()},
            swings_s=tuple((_num(a), _num(b), str(kind)) for a, b, kind in
                           d.get("swings_s") or ()),
            last_double_sided_t_s=_opt_num(d.get("last_double_sided_t_s")),
            intervals_s={str(e): tuple((_num(iv[0]), _num(iv[1])) for iv in ivs)
                         for e, ivs in _map(d.get("intervals_s")).items()},
            count_raw=({str(k): int(v) for k, v in raw.items()}
                       if isinstance(raw, Mapping) else None),
            durations_s={str(e): _nums(v) for e, v in _map(d.get("durations_s")).items()} or {
                str(e): tuple(_num(iv[1]) - _num(iv[0]) for iv in ivs)
                for e, ivs in _map(d.get("intervals_s")).items()},
        )


@dataclass(frozen=True)
class LashComparison:
    measured: LashPassages | None
    simulated: LashPassages | None
    simulated_from_signals: LashPassages | None
    rule: str

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LashComparison:
        return cls(_part(LashPassages.from_dict, d.get("measured")),
                   _part(LashPassages.from_dict, d.get("simulated")),
                   _part(LashPassages.from_dict, d.get("simulated_from_signals")),
                   str(d.get("rule") or ""))


@dataclass(frozen=True)
class ChannelFit:
    nrmse: Mapping[str, float]  # window key ("1.0", "1.4") -> NRMSE


@dataclass(frozen=True)
class Comparison:
    """The metrics of one test; :meth:`to_dict` is the JSON form (NaN as None)."""

    windows_s: tuple[float, ...]
    channels: Mapping[str, ChannelFit]
    first_mode: FirstMode | None
    axle_mode: Mapping[str, AxleMode]
    lash: LashComparison | None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = _json(self)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Comparison:
        """From :meth:`to_dict`'s form (a summary's ``comparison``)."""
        return cls(
            windows_s=_nums(d.get("windows_s")),
            channels={str(ch): ChannelFit({str(k): _num(v) for k, v in
                                           _map(_map(c).get("nrmse")).items()})
                      for ch, c in _map(d.get("channels")).items()},
            first_mode=_part(FirstMode.from_dict, d.get("first_mode")),
            axle_mode={str(ch): AxleMode.from_dict(a)
                       for ch, a in _map(d.get("axle_mode")).items() if isinstance(a, Mapping)},
            lash=_part(LashComparison.from_dict, d.get("lash")),
        )


# fields left out of the JSON when None (they were optional keys of the summary's dicts)
_OMIT_NONE = {(DecayFit, "note"), (LashPassages, "count_raw")}


def _json(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _json(getattr(v, f.name)) for f in dataclasses.fields(v)
                if not ((type(v), f.name) in _OMIT_NONE and getattr(v, f.name) is None)}
    if isinstance(v, Mapping):
        return {str(k): _json(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_json(x) for x in v]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    return v
