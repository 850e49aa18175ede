"""Import a python-can log into the project's MCAP layout: :func:`import_log`.

The log's frames are fed, with their own timestamps, to a :class:`daq.recorder.Recorder`
(continuous, no trigger), so the file is written exactly as a live recording of the same
frames would be: every raw frame kept, signals decoded with the DBC, counter anomalies and
gaps counted by the codec, whatever MCAP encoding the recorder writes. The ``rigtwin.test``
metadata names the source file, its sha256, its format and the DBC.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import can

from daq.bus import RxMessage
from daq.canfilter import CanFilters
from daq.errors import ConfigError
from daq.logsource import LogSource
from daq.outputs import check_output
from daq.recorder import Recorder, RecordingSummary
from daq.schema import DEFAULT_LAYOUT

PROGRESS_STEP = 2048  # frames per progress callback


@dataclass(frozen=True)
class ImportResult:
    source: Path
    output: Path
    source_sha256: str
    summary: RecordingSummary


def default_output(log: Path, out_dir: Path | None = None) -> Path:
    """``x.blf`` -> ``x.mcap`` (``x.asc.gz`` -> ``x.mcap``), beside the log or in ``out_dir``."""
    name = log.name
    for suffix in reversed(log.suffixes):
        name = name[: -len(suffix)]
        if suffix.lower() != ".gz":
            break
    return (out_dir if out_dir is not None else log.parent) / f"{name}.mcap"


def parse_channel_map(items: list[str] | None) -> dict[str, str]:
    """``["0=can0", "vcan1=rig"]`` -> ``{"0": "can0", "vcan1": "rig"}``."""
    out: dict[str, str] = {}
    for item in items or []:
        for part in item.split(","):
            if not part:
                continue
            key, sep, value = part.partition("=")
            if not sep or not key or not value:
                raise ConfigError(f"--channel-map {part!r}: expected LOG_CHANNEL=NAME, "
                                  "e.g. 0=can0")
            out[key] = value
    return out


def import_log(log: str | Path, out: str | Path, *, dbc: str | Path | None = None,
               channel_map: Mapping[str, str] | None = None,
               filters: CanFilters | None = None, force: bool = False,
               progress: Callable[[int], None] | None = None,
               sample_rates_hz: Mapping[str, float] | None = None,
               layout: str = DEFAULT_LAYOUT) -> ImportResult:
    """Write the frames of ``log`` (those ``filters`` pass) to the MCAP ``out``.

    ``progress(n)`` is called with the frames read since the last call (python-can's readers
    do not tell their file position, so there is no total). ``out`` must not exist unless
    ``force``, and is never the log itself; a log that fails to read part-way leaves no
    output. ``sample_rates_hz`` overrides the DBC's node rate per message (a rig file's
    ``[sample_rate_hz]`` for messages without a counter).
    """
    if Path(log).suffix.lower() == ".mcap":
        raise ConfigError(f"{log}: already an MCAP recording; nothing to import")
    src = LogSource(log, dbc=dbc, channel_map=channel_map, filters=filters)
    out = Path(out)
    check_output(out, force=force, inputs=(src.path,), what="import")
    meta = src.source_metadata()
    first = next(src.messages(), None)
    with src, Recorder(out, dbc=src.dbc, force=force, fsync=False,
                       sample_rates_hz=sample_rates_hz, layout=layout,
                       start_ns=None if first is None else first[0],
                       extra_metadata=meta,
                       config={"import": meta}) as rec:
        n = 0
        try:
            for t_ns, m in src.messages():
                rec.on_frame(_rx(m, t_ns))
                n += 1
                if progress is not None and n % PROGRESS_STEP == 0:
                    progress(PROGRESS_STEP)
        except BaseException:
            # a log unreadable part-way (or Ctrl-C): no half import left looking complete
            with contextlib.suppress(Exception):
                rec.close()
            with contextlib.suppress(OSError):
                out.unlink()
            raise
        summary = rec.close()
    if progress is not None and n % PROGRESS_STEP:
        progress(n % PROGRESS_STEP)
    return ImportResult(src.path, out, meta["source_sha256"], summary)


def _rx(m: can.Message, t_ns: int) -> RxMessage:
    """The frame with its rounded integer-ns time, which the recorder takes as is."""
    rx = RxMessage(
        timestamp=t_ns / 1e9, arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
        is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame, channel=m.channel,
        dlc=m.dlc, data=m.data, is_fd=m.is_fd, is_rx=m.is_rx, bitrate_switch=m.bitrate_switch,
        error_state_indicator=m.error_state_indicator, check=False)
    rx.t_ns = t_ns
    return rx
