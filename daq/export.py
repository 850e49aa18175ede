"""Export the raw frames of a recording through python-can's log writers.

Formats are registered in :data:`EXPORT_FORMATS` (name -> suffix and writer factory); MF4 is
registered only when python-can's ``mf4`` extra (asammdf) is importable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from daq.errors import ConfigError, RecordingError
from daq.mcapio import iter_raw
from daq.outputs import check_output, claimed_output
from daq.schema import RawFrame


@dataclass(frozen=True)
class ExportFormat:
    name: str
    suffix: str
    factory: Callable[[Path], Any]  # returns a can.io MessageWriter
    description: str


def _candump(path: Path) -> Any:
    return can.CanutilsLogWriter(path, channel="can0")


EXPORT_FORMATS: dict[str, ExportFormat] = {
    "candump": ExportFormat("candump", ".log", _candump, "candump -L log (canplayer input)"),
    "asc": ExportFormat("asc", ".asc", can.ASCWriter, "Vector ASCII log"),
    "blf": ExportFormat("blf", ".blf", can.BLFWriter, "Vector binary log"),
    "csv": ExportFormat("csv", ".csv", can.CSVWriter, "python-can CSV"),
}

try:  # MF4 needs python-can's optional asammdf dependency
    import asammdf  # noqa: F401

    EXPORT_FORMATS["mf4"] = ExportFormat("mf4", ".mf4", can.MF4Writer, "ASAM MDF4 bus logging")
except ImportError:
    pass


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


def export(src: str | Path, fmt: str, dst: str | Path | None = None, *,
           force: bool = False) -> tuple[Path, int]:
    """Write every raw frame of ``src`` to ``dst`` (default: ``src`` with the format's suffix).

    ``dst`` must not exist unless ``force``, and is never ``src`` (hard links included).
    Returns the output path and the number of frames written.
    """
    spec = EXPORT_FORMATS.get(fmt)
    if spec is None:
        raise ConfigError(f"export format {fmt!r}: expected one of "
                          f"{', '.join(sorted(EXPORT_FORMATS))}")
    src = Path(src)
    out = Path(dst) if dst is not None else src.with_suffix(spec.suffix)
    if out.resolve() == src.resolve():
        raise ConfigError(f"{out}: output would overwrite the recording")
    check_output(out, force=force, inputs=(src,), what="export")
    frames = iter_raw(src)
    first = next(frames, None)  # read errors surface before the output exists
    count = 0
    # claimed (O_EXCL) while python-can's writer fills it; removed if the export fails
    with claimed_output(out, force=force, inputs=(src,), what="export"):
        try:
            writer = spec.factory(out)
        except OSError as exc:
            raise RecordingError(f"{out}: cannot create: {exc.strerror}") from exc
        try:
            if first is not None:
                writer.on_message_received(frame_to_message(first))
                count = 1
                for frame in frames:
                    writer.on_message_received(frame_to_message(frame))
                    count += 1
        finally:
            writer.stop()
    return out, count
