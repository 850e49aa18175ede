"""The metrics of one test as typed records (built by :func:`twin.analysis.metrics.compare`).

The views and the CLI read the attributes; :meth:`Comparison.to_dict` is the JSON form of the
summary (field order is the key order; NaN becomes null). A number that could not be estimated
is NaN; a part that was not computed at all (a channel missing from the recording) is absent
from its mapping, or None.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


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

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CycleFit:
        """From ``metrics.per_cycle``'s dict."""
        args: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**args)


@dataclass(frozen=True)
class FirstMode:
    """The first (shuffle) mode: the model's, and measured / simulated per cycle."""

    model_hz: float
    signal: str
    lowpass_hz: float
    measured: CycleFit | None
    simulated: CycleFit | None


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
        return cls(hz=d["hz"], damping_ratio=d["damping_ratio"], extrema=d["extrema"],
                   note=d.get("note"), window_s=(d["window_s"][0], d["window_s"][1]))


@dataclass(frozen=True)
class AxleMode:
    model_hz: float
    measured: DecayFit | None
    simulated: DecayFit | None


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
    double_sided: bool
    pattern: str
    pattern_by_element: Mapping[str, str]
    swings_s: tuple[tuple[float, float, str], ...]  # (start, end, "single" | "double")
    last_double_sided_t_s: float | None
    intervals_s: Mapping[str, tuple[tuple[float, float], ...]]
    count_raw: Mapping[str, int] | None = None  # the solver timeline's every crossing

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LashPassages:
        """From ``metrics.lash_from_signals`` / ``lash_from_timeline``'s dict."""
        return cls(
            crossings=tuple(Crossing(c["t_s"], c["element"], c["kind"], c["side"])
                            for c in d["crossings"]),
            count=dict(d["count"]),
            first_separation_t_s=d["first_separation_t_s"],
            double_sided=d["double_sided"],
            pattern=d["pattern"],
            pattern_by_element=dict(d["pattern_by_element"]),
            swings_s=tuple((a, b, kind) for a, b, kind in d["swings_s"]),
            last_double_sided_t_s=d["last_double_sided_t_s"],
            intervals_s={e: tuple((iv[0], iv[1]) for iv in ivs)
                         for e, ivs in d["intervals_s"].items()},
            count_raw=dict(d["count_raw"]) if "count_raw" in d else None,
        )


@dataclass(frozen=True)
class LashComparison:
    measured: LashPassages | None
    simulated: LashPassages | None
    simulated_from_signals: LashPassages | None = None
    rule: str = ""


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


# fields left out of the JSON when None (they were optional keys of the summary's dicts)
_OMIT_NONE = {(DecayFit, "note"), (LashPassages, "count_raw")}


def _json(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _json(getattr(v, f.name)) for f in dataclasses.fields(v)
                if not ((type(v), f.name) in _OMIT_NONE and getattr(v, f.name) is None)}
    if isinstance(v, Mapping):
        return {str(k): _json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_json(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    return v
