"""Any CAN log python-can reads (.asc .blf .log .csv .mf4 .trc .db, also ``.gz``) as a
:class:`daq.source.RecordingSource`: :class:`LogSource`.

Every stream is one pass over the file through python-can's ``LogReader`` (which iterates), so
memory stays bounded whatever the log's length; each call of :meth:`LogSource.frames`,
:meth:`~LogSource.samples` or :meth:`~LogSource.events` reads the file again. Samples are
decoded with :class:`daq.codec.Codec` and the given DBC exactly as the recorder decodes a live
bus: the counter and gap events are the codec's, error frames are ``bus_error`` events and the
magnet release of ``RIG_STATUS`` is a ``release`` event, as in a live recording.

Timestamps: python-can hands out float seconds, which at today's epoch carry ~0.24 µs. They
become integer ns rounded to the format's resolution (:data:`LOG_FORMATS`; 1 µs for every
text format, which writes 6 decimals, and for BLF/SQLite/MF4, whose float cannot carry more).
ASC logs are read with absolute times: the ``Begin Triggerblock`` date (1 ms resolution in the
files python-can writes) plus µs offsets.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import heapq
import io
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
from can.io.generic import TextIOMessageReader
from can.io.player import MESSAGE_READERS

from daq.canfilter import CanFilters
from daq.codec import Codec, CodecEvent, DecodedSample
from daq.errors import RecordingError
from daq.mcapio import Event
from daq.schema import DEFAULT_DBC, TEST_METADATA, RawFrame
from daq.source import SignalColumns, sample_table
from daq.trigger import ReleaseDetector, TriggerConfig

#: metadata record of a log source (and of an imported file): where the frames came from
SOURCE_METADATA = "rigtwin.source"
#: samples are handed out once the receive time is this far past them: the codec times a late
#: (reordered) frame at most a few sample periods back, far inside it
REORDER_HORIZON_NS = 1_000_000_000


@dataclass(frozen=True)
class LogFormat:
    name: str
    suffix: str
    resolution_ns: int  # timestamps are rounded to this
    description: str
    reader_kwargs: Mapping[str, Any] | None = None


LOG_FORMATS: dict[str, LogFormat] = {f.suffix: f for f in (
    LogFormat("asc", ".asc", 1000, "Vector ASCII log", {"relative_timestamp": False}),
    LogFormat("blf", ".blf", 1000, "Vector binary log"),
    LogFormat("candump", ".log", 1000, "candump -L log"),
    LogFormat("csv", ".csv", 1000, "python-can CSV"),
    LogFormat("mf4", ".mf4", 1000, "ASAM MDF4 bus logging (needs python-can[mf4])"),
    LogFormat("trc", ".trc", 1000, "PEAK PCAN-View trace"),
    LogFormat("db", ".db", 1000, "python-can SQLite"),
)}


def log_format(path: str | Path) -> LogFormat | None:
    """The format of ``path`` by its suffix (``x.asc.gz`` is ASC), None when python-can reads
    no such log."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    return LOG_FORMATS.get(suffixes[-1]) if suffixes else None


def supported_suffixes() -> str:
    return ", ".join(sorted(LOG_FORMATS))


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror}") from exc
    return h.hexdigest()


class LogSource:
    """A python-can log read as a recording (see the module doc); close() safe twice.

    Parameters
    ----------
    path : the log; its suffix picks the python-can reader.
    dbc : DBC decoding the frames (default: the shipped rig DBC).
    channel_map : log channel (as text, e.g. ``"0"`` for ASC/BLF channel 1, ``"can0"``) ->
        channel name stored in the frames; other channels keep their own name.
    filters : keep only the frames these python-can filters pass.
    sample_rates_hz : node-rate override per message (see :class:`daq.codec.Codec`).
    """

    def __init__(self, path: str | Path, *, dbc: str | Path | None = None,
                 channel_map: Mapping[str, str] | None = None,
                 filters: CanFilters | None = None,
                 sample_rates_hz: Mapping[str, float] | None = None) -> None:
        self.path = Path(path)
        fmt = log_format(self.path)
        if fmt is None:
            raise RecordingError(f"{self.path}: not a log format python-can reads (expected "
                                 f"one of .mcap, {supported_suffixes()}, optionally .gz)")
        if not self.path.is_file():
            raise RecordingError(f"{self.path}: no such recording")
        self.format = fmt
        self.dbc = Path(dbc) if dbc is not None else DEFAULT_DBC
        self._rates = dict(sample_rates_hz or {})
        self.codec = Codec(self.dbc, sample_rates_hz=self._rates)  # a bad DBC fails here
        self._channel_map = dict(channel_map or {})
        self.filters = filters or CanFilters()
        self._range: tuple[int | None, int | None] | None = None
        self._sha: str | None = None
        self._open: list[Any] = []  # readers of unfinished passes, closed by close()

    def __enter__(self) -> LogSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the readers of passes left unfinished; safe twice."""
        while self._open:
            _stop(self._open.pop())

    # ----------------------------------------------------------------- reading
    def _reader(self) -> Any:
        kwargs = dict(self.format.reader_kwargs or {})
        try:
            if self.path.suffix.lower() != ".gz":
                return can.LogReader(self.path, **kwargs)
            # python-can's LogReader drops the reader's options for a .gz: open it here
            reader_type = MESSAGE_READERS[self.format.suffix]
            text = issubclass(reader_type, TextIOMessageReader)
            gz = gzip.open(self.path, "rt" if text else "rb")  # noqa: SIM115 - reader's stop()
            return reader_type(gz, **kwargs)  # type: ignore[arg-type]  # readers take files
        except ImportError as exc:
            raise RecordingError(f"{self.path}: reading {self.format.name} needs an optional "
                                 f"package ({exc.name or exc}); pip install 'python-can[mf4]'"
                                 ) from exc
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot read: {exc.strerror or exc}") from exc
        except Exception as exc:  # python-can's readers raise what their parser hits
            raise RecordingError(f"{self.path}: cannot read as {self.format.name} log: "
                                 f"{exc}") from exc

    def messages(self, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[int, can.Message]]:
        """``(t_ns, message)`` per frame the filters pass, in file order, channel mapped."""
        reader = self._reader()
        self._open.append(reader)
        res = self.format.resolution_ns
        scale = 1e9 / res
        cmap, flt = self._channel_map, self.filters
        n = 0
        try:
            it = iter(reader)
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    break
                except Exception as exc:
                    raise RecordingError(f"{self.path}: cannot read {self.format.name} log "
                                         f"after frame {n}: {exc}") from exc
                n += 1
                if flt and not flt.matches(msg.arbitration_id):
                    continue
                t_ns = round(msg.timestamp * scale) * res
                if start_ns is not None and t_ns < start_ns:
                    continue
                if end_ns is not None and t_ns >= end_ns:
                    continue
                if msg.channel is not None:
                    key = str(msg.channel)
                    msg.channel = cmap.get(key, key)
                yield t_ns, msg
        finally:
            if reader in self._open:
                self._open.remove(reader)
            _stop(reader)

    def bus_frames(self, start_ns: int | None = None,
                   end_ns: int | None = None) -> Iterator[tuple[int, can.Message]]:
        return self.messages(start_ns, end_ns)

    def frames(self, start_ns: int | None = None,
               end_ns: int | None = None) -> Iterator[RawFrame]:
        for t_ns, m in self.messages(start_ns, end_ns):
            yield RawFrame(
                t_ns=t_ns, arbitration_id=m.arbitration_id, data=bytes(m.data),
                is_extended_id=bool(m.is_extended_id),
                channel="" if m.channel is None else str(m.channel),
                dlc=m.dlc, is_rx=bool(m.is_rx), is_fd=bool(m.is_fd),
                bitrate_switch=bool(m.bitrate_switch),
                error_state_indicator=bool(m.error_state_indicator),
                is_remote_frame=bool(m.is_remote_frame), is_error_frame=bool(m.is_error_frame))

    def _decoded(self, ids: set[tuple[int, bool]] | None = None,
                 stop_after_ns: int | None = None
                 ) -> Iterator[tuple[int, DecodedSample | CodecEvent]]:
        """``(rx_t_ns, sample or event)`` in receive order, as the recorder sees them."""
        codec = Codec(self.dbc, sample_rates_hz=self._rates)
        detector = ReleaseDetector(TriggerConfig())
        for t_ns, m in self.messages():
            if stop_after_ns is not None and t_ns > stop_after_ns:
                return
            if m.is_error_frame:
                yield t_ns, CodecEvent(t_ns, "bus_error", f"0x{m.arbitration_id:X}",
                                       "error frame", {"id": m.arbitration_id,
                                                       "data": list(m.data)})
                continue
            if m.is_remote_frame or (ids is not None and
                                     (m.arbitration_id, bool(m.is_extended_id)) not in ids):
                continue
            sample, events = codec.decode(m.arbitration_id, bytes(m.data), t_ns,
                                          bool(m.is_extended_id))
            for ev in events:
                yield t_ns, ev
            if sample is not None:
                yield t_ns, sample
                for det in detector.feed(sample):
                    if det.kind == "release":
                        yield t_ns, CodecEvent(det.t_ns, "release",
                                               f"{sample.message}.{det.signal}",
                                               f"{det.signal} released", {"signal": det.signal})
        for ev in codec.finish():
            yield ev.t_ns, ev

    def samples(self, messages: Iterable[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[DecodedSample]:
        """By sample time: a heap holds the samples of the last :data:`REORDER_HORIZON_NS`."""
        ids = None
        if messages is not None:
            infos = self.codec.messages
            ids = {(infos[m].frame_id, infos[m].is_extended) for m in messages if m in infos}
        stop = None if end_ns is None else end_ns + REORDER_HORIZON_NS
        heap: list[tuple[int, int, DecodedSample]] = []
        push, pop = heapq.heappush, heapq.heappop
        pos = 0
        for rx_ns, item in self._decoded(ids, stop):
            if not isinstance(item, DecodedSample):
                continue
            if (start_ns is not None and item.t_ns < start_ns) or \
                    (end_ns is not None and item.t_ns >= end_ns):
                continue
            pos += 1
            push(heap, (item.t_ns, pos, item))
            while heap and heap[0][0] < rx_ns - REORDER_HORIZON_NS:
                yield pop(heap)[2]
        while heap:
            yield pop(heap)[2]

    def signal_table(self, messages: Iterable[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None) -> dict[str, SignalColumns]:
        """:meth:`samples` as columns (:func:`daq.source.sample_table`)."""
        return sample_table(self.samples(messages, start_ns, end_ns))

    def events(self) -> Iterator[Event]:
        for _t, item in self._decoded():
            if isinstance(item, CodecEvent):
                yield Event(item.t_ns, item.kind, item.source, item.detail, dict(item.data))

    # ----------------------------------------------------------------- what and when
    def sha256(self) -> str:
        if self._sha is None:
            self._sha = file_sha256(self.path)
        return self._sha

    def source_metadata(self) -> dict[str, str]:
        return {"source_file": self.path.name, "source_sha256": self.sha256(),
                "source_format": self.format.name, "dbc_file": self.dbc.name,
                "timestamp_resolution_ns": str(self.format.resolution_ns),
                "channel_map": ",".join(f"{k}={v}" for k, v in self._channel_map.items()),
                "filter": self.filters.text()}

    def metadata(self) -> dict[str, dict[str, str]]:
        src = self.source_metadata()
        return {SOURCE_METADATA: src, TEST_METADATA: {"dbc_file": src["dbc_file"]}}

    def time_range_ns(self) -> tuple[int | None, int | None]:
        """First and last frame times: the first from the head of the file; the last from the
        tail for an uncompressed candump log, otherwise from one pass (remembered)."""
        if self._range is None:
            first = next(self.messages(), None)
            if first is None:
                self._range = (None, None)
            else:
                last = self._candump_tail() if not self.filters else None
                if last is None:
                    for last, _m in self.messages():  # noqa: B007 - the last one is wanted
                        pass
                self._range = (first[0], last)
        return self._range

    def _candump_tail(self) -> int | None:
        if self.format.name != "candump" or self.path.suffix.lower() == ".gz":
            return None
        try:
            with open(self.path, "rb") as fh:
                size = fh.seek(0, io.SEEK_END)
                fh.seek(max(0, size - 4096))
                tail = fh.read().decode("ascii", errors="replace").splitlines()
        except OSError:
            return None
        for line in reversed(tail[1:] if len(tail) > 1 else tail):
            if line.strip():
                try:
                    msgs = list(can.CanutilsLogReader(io.StringIO(line + "\n")))
                except Exception:  # not a frame line: read the whole file instead
                    return None
                if msgs:
                    res = self.format.resolution_ns
                    return round(msgs[-1].timestamp * 1e9 / res) * res
                return None
        return None


def _stop(reader: Any) -> None:
    with contextlib.suppress(Exception):  # closing a reader that failed part-way
        reader.stop()
