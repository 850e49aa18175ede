"""Export a recording (MCAP or any CAN log, through :func:`daq.readers.open_source`): the raw
frames through python-can's log writers, or the decoded signals as a table
(:mod:`daq.signalexport`: CSV, Parquet).

Formats are registered in :data:`EXPORT_FORMATS` (name -> suffix and writer factory); MF4 is
registered only when python-can's ``mf4`` extra (asammdf) is importable. Without a format name
the output's suffix picks one (:func:`format_for`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from daq.canfilter import CanFilters
from daq.errors import ConfigError, RecordingError
from daq.outputs import check_output, claimed_output
from daq.readers import open_source
from daq.schema import RawFrame


@dataclass(frozen=True)
class ExportFormat:
    name: str
    suffix: str
    factory: Callable[[Path], Any] | None  # a can.io MessageWriter; None: a signal table
    description: str


def _candump(path: Path) -> Any:
    return can.CanutilsLogWriter(path, channel="can0")


class _SqliteWriter(can.SqliteWriter):
    """python-can 4.6's SqliteWriter drops what is still queued when stop() comes while its
    thread writes a full batch: wait for the queue to drain first."""

    def stop(self) -> None:
        while not self.buffer.empty() and self._writer_thread.is_alive():
            time.sleep(0.01)
        super().stop()


EXPORT_FORMATS: dict[str, ExportFormat] = {
    "candump": ExportFormat("candump", ".log", _candump, "candump -L log (canplayer input)"),
    "asc": ExportFormat("asc", ".asc", can.ASCWriter, "Vector ASCII log"),
    "blf": ExportFormat("blf", ".blf", can.BLFWriter, "Vector binary log"),
    "csv": ExportFormat("csv", ".csv", can.CSVWriter, "python-can CSV"),
    "trc": ExportFormat("trc", ".trc", can.TRCWriter,
                        "PEAK trace 2.1 (no remote or error frames: python-can skips them)"),
    "db": ExportFormat("db", ".db", _SqliteWriter, "python-can SQLite"),
    "signals-csv": ExportFormat("signals-csv", ".csv", None,
                                "decoded signals, one column per signal (physical units)"),
    "parquet": ExportFormat("parquet", ".parquet", None,
                            "decoded signals as Parquet (needs pyarrow: rigtwin[parquet])"),
}

try:  # MF4 needs python-can's optional asammdf dependency
    import asammdf  # noqa: F401

    EXPORT_FORMATS["mf4"] = ExportFormat("mf4", ".mf4", can.MF4Writer, "ASAM MDF4 bus logging")
except ImportError:
    pass

#: suffix -> format when --format is not given (.csv is python-can's frame CSV)
_BY_SUFFIX = {".log": "candump", ".asc": "asc", ".blf": "blf", ".csv": "csv", ".trc": "trc",
              ".db": "db", ".parquet": "parquet", ".mf4": "mf4"}


def format_for(fmt: str | None, dst: str | Path | None) -> ExportFormat:
    """The format named ``fmt``, or the one ``dst``'s suffix says; ConfigError otherwise."""
    if fmt is None:
        if dst is None:
            raise ConfigError("export: give --format or an -o output whose suffix names one")
        suffix = Path(dst).suffix.lower()
        fmt = _BY_SUFFIX.get(suffix)
        if fmt is None or fmt not in EXPORT_FORMATS:
            known = ", ".join(s for s, f in sorted(_BY_SUFFIX.items()) if f in EXPORT_FORMATS)
            raise ConfigError(f"{dst}: no export format for suffix {suffix or '(none)'!r}; "
                              f"use --format or one of {known}")
    spec = EXPORT_FORMATS.get(fmt)
    if spec is None:
        raise ConfigError(f"export format {fmt!r}: expected one of "
                          f"{', '.join(sorted(EXPORT_FORMATS))}")
    return spec


def frame_to_message(frame: RawFrame) -> can.Message:
    return can.Message(
        timestamp=frame.t_ns / 1e9,
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=frame.is_error_frame,
        channel=frame.channel or None,
        dlc=len(frame.data) if frame.is_fd else frame.dlc,
        data=frame.data,
        is_fd=frame.is_fd,
        is_rx=frame.is_rx,
        bitrate_switch=frame.bitrate_switch,
        error_state_indicator=frame.error_state_indicator,
        check=False,
    )


def export(src: str | Path, fmt: str | None = None, dst: str | Path | None = None, *,
           force: bool = False, dbc: str | Path | None = None,
           filters: CanFilters | None = None, messages: list[str] | None = None,
           progress: Callable[[int], None] | None = None) -> tuple[Path, int]:
    """Write the frames (or, for a signal format, the decoded samples) of ``src`` to ``dst``
    (default: ``src`` with the format's suffix).

    ``fmt`` None: from ``dst``'s suffix. ``filters`` keeps the frames (signal formats: the
    messages by frame id) they pass; ``messages`` limits a signal export to those DBC
    messages; ``dbc`` decodes a CAN log. ``dst`` must not exist unless ``force``, and is never
    ``src`` (hard links included). Returns the output path and the rows (frames or samples)
    written; ``progress(n)`` is told of every 1024.
    """
    spec = format_for(fmt, dst)
    src = Path(src)
    out = Path(dst) if dst is not None else src.with_suffix(spec.suffix)
    if out.resolve() == src.resolve():
        raise ConfigError(f"{out}: output would overwrite the recording")
    check_output(out, force=force, inputs=(src,), what="export")
    if spec.factory is None:
        from daq.signalexport import export_signals  # lazy: pulls in pyarrow for Parquet

        return out, export_signals(src, out, spec.name, force=force, dbc=dbc, filters=filters,
                                   messages=messages, progress=progress)
    count = 0
    with open_source(src, dbc=dbc) as source:
        frames = source.frames()  # with channel and direction, which bus_frames drops
        first = next(frames, None)  # read errors surface before the output exists
        # claimed (O_EXCL) while python-can's writer fills it; removed if the export fails
        with claimed_output(out, force=force, inputs=(src,), what="export"):
            try:
                writer = spec.factory(out)
            except OSError as exc:
                raise RecordingError(f"{out}: cannot create: {exc.strerror}") from exc
            try:
                if first is not None:
                    for frame in _chain(first, frames):
                        if filters and not filters.matches(frame.arbitration_id):
                            continue
                        writer.on_message_received(frame_to_message(frame))
                        count += 1
                        if progress is not None and count % 1024 == 0:
                            progress(1024)
            finally:
                writer.stop()
    if progress is not None and count % 1024:
        progress(count % 1024)
    return out, count


def _chain(first: RawFrame, rest: Iterator[RawFrame]) -> Iterator[RawFrame]:
    yield first
    yield from rest
