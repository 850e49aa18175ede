"""What every subcommand shares: turning package errors into one line and an exit code, and
the argparse ``type=`` functions that reject bad numbers before anything runs (exit 2)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from rigtwin.errors import RigtwinError

if TYPE_CHECKING:
    from twin.analysis.rigfile import RigDescription

# Upper bounds shared by several commands (documented in the options' help and README).
MAX_WALL_S = 1e7  # a wait of ~115 days; beyond, threading's timeouts overflow
MAX_EMULATED_PHASE_S = 30.0  # the emulator holds ~40 MB per test second in memory
MAX_TRIGGER_S = 600.0  # pre/post-trigger time of the recorder (the pre-time is held in memory)
MAX_SEED = 2**32 - 1


def run_reporting_errors(name: str, run: Callable[[], int], *,
                         usage: tuple[type[Exception], ...] = (),
                         also: tuple[type[Exception], ...] = ()) -> int:
    """Call ``run``; a RigtwinError (DaqError, TwinError; and any of ``also``, e.g. OSError) becomes
    ``rigtwin NAME: error: ...`` and exit 1, one of ``usage`` (options refused together) the
    same line and exit 2; Ctrl-C before a command installed its own handlers becomes exit 130,
    never a traceback."""
    reported: tuple[type[Exception], ...] = (RigtwinError, *also)
    try:
        return run()
    except reported as exc:
        print(f"rigtwin {name}: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, usage) else 1
    except KeyboardInterrupt:
        print(f"rigtwin {name}: interrupted", file=sys.stderr)
        return 130


def _bounds_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    if hi == math.inf:
        return f"{'>' if lo_open else '>='} {lo:g}"
    left, right = "(" if lo_open else "[", ")" if hi_open else "]"
    return f"in {left}{lo:g}, {hi:g}{right}"


N = TypeVar("N", int, float)


def _convert(kind: Callable[[str], N], text: str, expected: str) -> N:
    try:
        return kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None


def float_in(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
             hi_open: bool = False, name: str = "") -> Callable[[str], float]:
    """An argparse ``type=``: a finite float within the bounds (nan, inf and words refused).

    Also a plain validator: ``float_in(0, 1)("0.5") == 0.5``; a bad value raises
    ``argparse.ArgumentTypeError`` whose text argparse prefixes with the option's name.
    """
    where = "" if lo == -math.inf and hi == math.inf else " " + _bounds_text(
        lo, hi, lo_open, hi_open)

    def parse(text: str) -> float:
        value = _convert(float, text, f"a number{where}")
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number{where}, got {text!r}")
        if value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi):
            raise argparse.ArgumentTypeError(f"must be{where}, got {text!r}")
        return value

    parse.__name__ = name or "float"
    return parse


def int_in(lo: int, hi: int | None = None, *, name: str = "") -> Callable[[str], int]:
    """An argparse ``type=``: a whole number lo..hi (hi None: no upper bound)."""
    where = f">= {lo}" if hi is None else f"in {lo}..{hi}"

    def parse(text: str) -> int:
        value = _convert(int, text, f"a whole number {where}")
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"must be {where}, got {text!r}")
        return value

    parse.__name__ = name or "int"
    return parse


finite_float = float_in(name="finite_float")
positive_float = float_in(0.0, lo_open=True, name="positive_float")
nonneg_float = float_in(0.0, name="nonneg_float")
#: the largest count an option takes: what fits a C int, for the libraries a count reaches
MAX_COUNT = 2**31 - 1
positive_int = int_in(1, MAX_COUNT, name="positive_int")
nonneg_int = int_in(0, MAX_COUNT, name="nonneg_int")
#: a wall-clock duration (record/live/view --duration)
wall_seconds = float_in(0.0, MAX_WALL_S, lo_open=True, name="wall_seconds")
seed_int = int_in(0, MAX_SEED, name="seed")
test_id_int = int_in(0, 65535, name="test_id")  # RIG_STATUS carries it in 16 bits
#: released mass per side, as twin.experiments.registry accepts it
mass_kg = float_in(0.0, 1000.0, name="mass_kg")
#: MCAP chunk interval (record/live --chunk-interval): at most 1 s of data at risk per chunk
chunk_seconds = float_in(0.0, 1.0, lo_open=True, name="chunk_seconds")
trigger_pre_seconds = float_in(0.0, MAX_TRIGGER_S, name="trigger_pre_seconds")
trigger_post_seconds = float_in(0.0, MAX_TRIGGER_S, lo_open=True, name="trigger_post_seconds")


def add_dbc_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--dbc FILE``: the DBC decoding a python-can log's frames (default: the shipped one)."""
    parser.add_argument("--dbc", type=Path, default=None, metavar="FILE",
                        help="DBC decoding the frames of a CAN log (default: the shipped rig "
                             "DBC; an MCAP recording carries its own decoded signals)")


def add_filter_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--filter ID:MASK[,...]``: python-can's CAN id filters (``ID~MASK`` inverts)."""
    parser.add_argument("--filter", action="append", default=None, metavar="ID:MASK",
                        dest="can_filter",
                        help="keep only frames with id & MASK == ID & MASK (hex, python-can "
                             "syntax; ID~MASK keeps the others); comma-separated or repeated: "
                             "any match keeps a frame")
def add_layout_argument(p: argparse.ArgumentParser | argparse._ArgumentGroup,
                        default: str | None = "per-sample") -> None:
    """``--layout per-sample|batched``: the recording layout of format 2 (README)."""
    p.add_argument("--layout", choices=("per-sample", "batched"), default=default,
                   help="format 2 layout: per-sample (one MCAP message per frame and per "
                        "sample; viewers plot it directly) or batched (one per 50 ms and "
                        "topic: ~4x smaller, cheaper to record)"
                        + (f"; default {default}" if default else
                           "; default: the other layout of a format 2 input, else per-sample"))


def add_rig_argument(p: argparse.ArgumentParser) -> None:
    """``--rig RIG.toml``: the rig description file (twin.analysis.rigfile); it names its DBC,
    so it stands for ``--dbc`` too."""
    p.add_argument("--rig", type=Path, default=None, metavar="RIG.toml",
                   help="rig description file: its DBC and which signal is which measurement, "
                        "gauge calibration, sample rates (default: the shipped rig)")


def rig_dbc(rig: Path | None, dbc: Path | None = None) -> Path | None:
    """The DBC a command decodes with: ``--dbc`` if given, else the rig file's, else None (the
    shipped one). Loads and validates the rig file (a TwinError naming file and key)."""
    if dbc is not None or rig is None:
        return dbc
    from twin.analysis.rigfile import load_rig  # lazy: only commands given --rig need twin

    return load_rig(rig).dbc_path


def rig_trigger_fields(rig: RigDescription | None,
                       threshold_m_per_s2: float | None = None) -> dict[str, Any]:
    """TriggerConfig keyword arguments naming the rig's magnet/bar-accel signals (none for
    the shipped rig); ``accel_threshold_m_per_s2`` in the recorded signal's unit."""
    if rig is None:
        return {}
    fields = rig.trigger_fields()
    scale = float(fields.pop("accel_scale"))
    if threshold_m_per_s2 is not None:
        fields["accel_threshold_m_per_s2"] = threshold_m_per_s2 / abs(scale)
    return fields
