"""Open a recording for reading: the MCAP magic checks and a seeking reader whose failures
become :class:`RecordingError` naming the file (a truncated file points at ``rigtwin recover``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from mcap.reader import SeekingReader, make_reader

from daq.errors import RecordingError
from daq.mcapchunks import why as _why

MCAP_MAGIC = b"\x89MCAP0\r\n"
# A garbled file makes the mcap reader (and zstd/lz4 below it) raise almost anything:
# McapError, struct.error, OverflowError, ZstdError, KeyError... all mean "corrupt" here.
_READ_ERRORS = (Exception,)
#: magic, header, footer, magic: anything shorter cannot hold a complete MCAP
_MIN_COMPLETE_BYTES = 8 + 17 + 29 + 8


def check_complete(path: str | Path) -> Path:
    """Raise :class:`RecordingError` unless ``path`` starts and ends with the MCAP magic."""
    p = Path(path)
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
            fh.seek(max(0, size - len(MCAP_MAGIC)))
            tail = fh.read(len(MCAP_MAGIC))
    except FileNotFoundError as exc:
        raise RecordingError(f"{p}: no such recording") from exc
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read: {exc.strerror}") from exc
    if head != MCAP_MAGIC:
        raise RecordingError(f"{p}: not an MCAP file (bad magic)")
    if size < _MIN_COMPLETE_BYTES and tail == MCAP_MAGIC:
        raise RecordingError(f"{p}: only {size} bytes, the MCAP magic and no records: "
                             "an empty or cut file, not a recording")
    if size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC:
        raise RecordingError(f"{p}: truncated recording (no footer); "
                             f"rebuild it with 'rigtwin recover {p} OUT.mcap'")
    return p


@contextmanager
def open_recording(path: str | Path) -> Iterator[SeekingReader]:
    """A seeking reader on a complete recording; read errors become :class:`RecordingError`."""
    p = check_complete(path)
    fh: IO[bytes]
    with open(p, "rb") as fh:
        try:
            reader = make_reader(fh, validate_crcs=True)
            if not isinstance(reader, SeekingReader):  # pragma: no cover - files are seekable
                raise RecordingError(f"{p}: not seekable")
            if reader.get_summary() is None:
                raise RecordingError(f"{p}: recording has no summary section (corrupt); "
                                     f"try 'rigtwin recover {p} OUT.mcap'")
            yield reader
        except RecordingError:
            raise
        except _READ_ERRORS as exc:
            raise RecordingError(f"{p}: corrupt recording: {_why(exc)}") from exc
