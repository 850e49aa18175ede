"""Decoded signals of a recording as one table: CSV or Parquet, ready for pandas.

One row per decoded sample in sample-time order; columns ``t_ns`` (sample time, integer ns
since the epoch), ``t_s`` (seconds from the first sample), ``message``, then one column per
DBC signal named ``MESSAGE.signal`` in physical units (empty / null in the rows of other
messages). Parquet stores the DBC unit of each column in the field metadata (``unit``) and is
written in row groups, so memory stays bounded by one group.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cantools.database

from daq.canfilter import CanFilters
from daq.codec import DecodedSample
from daq.errors import ConfigError, DbcError, RecordingError
from daq.outputs import claimed_output
from daq.readers import open_source
from daq.schema import DBC_ATTACHMENT
from daq.source import RecordingSource

ROW_GROUP = 65536


def _database(src: RecordingSource) -> Any:
    """The DBC that decoded the samples: a log's codec, an MCAP's attached rig.dbc."""
    codec = getattr(src, "codec", None)
    if codec is not None:
        return codec.db
    attachments = getattr(src, "attachments", None)
    text = attachments().get(DBC_ATTACHMENT) if attachments is not None else None
    if text is None:
        raise RecordingError(f"{src.path}: no {DBC_ATTACHMENT} attachment: the signal names "
                             "are unknown")
    try:
        return cantools.database.load_string(text.decode(), database_format="dbc")
    except Exception as exc:  # cantools raises many types for a bad file
        raise DbcError(f"{src.path}: attached {DBC_ATTACHMENT} does not load: {exc}") from exc


def columns(db: Any, messages: list[str] | None,
            filters: CanFilters | None) -> dict[str, list[tuple[str, str]]]:
    """Message -> [(signal, unit)] of the messages exported, in DBC order."""
    names = [m.name for m in db.messages]
    if messages:
        unknown = [m for m in messages if m not in names]
        if unknown:
            raise ConfigError(f"--message {', '.join(unknown)}: not in the DBC (it has "
                              f"{', '.join(names)})")
    out: dict[str, list[tuple[str, str]]] = {}
    for m in db.messages:
        if messages and m.name not in messages:
            continue
        if filters and not filters.matches(m.frame_id):
            continue
        out[m.name] = [(s.name, s.unit or "") for s in m.signals]
    if not out:
        raise ConfigError("export: the --message/--filter choice leaves no DBC message")
    return out


def export_signals(src: Path, out: Path, fmt: str, *, force: bool = False,
                   dbc: str | Path | None = None, filters: CanFilters | None = None,
                   messages: list[str] | None = None,
                   progress: Callable[[int], None] | None = None) -> int:
    """Write the table (``fmt``: ``signals-csv`` or ``parquet``); returns the rows written."""
    with open_source(src, dbc=dbc) as source:
        cols = columns(_database(source), messages, filters)
        samples = source.samples(list(cols))
        header = [f"{m}.{s}" for m, sigs in cols.items() for s, _u in sigs]
        units = {f"{m}.{s}": u for m, sigs in cols.items() for s, u in sigs}
        with claimed_output(out, force=force, inputs=(src,), what="export"):
            if fmt == "parquet":
                return _parquet(out, samples, cols, header, units, progress)
            return _csv(out, samples, cols, header, progress)


def _rows(samples: Iterator[DecodedSample], cols: dict[str, list[tuple[str, str]]],
          header: list[str]) -> Iterator[tuple[int, float, str, list[float | None]]]:
    where = {h: i for i, h in enumerate(header)}
    index = {m: [(s, where[f"{m}.{s}"]) for s, _u in sigs] for m, sigs in cols.items()}
    t0: int | None = None
    for s in samples:
        if t0 is None:
            t0 = s.t_ns
        row: list[float | None] = [None] * len(header)
        values = s.values
        for name, i in index[s.message]:
            v = values.get(name)
            if v is None and name == "counter":
                v = s.counter
            row[i] = None if v is None else float(v)
        yield s.t_ns, (s.t_ns - t0) / 1e9, s.message, row


def _csv(out: Path, samples: Iterator[DecodedSample], cols: dict[str, list[tuple[str, str]]],
         header: list[str], progress: Callable[[int], None] | None) -> int:
    n = 0
    try:
        with open(out, "w", newline="") as fh:  # the claimed file, truncated and filled
            w = csv.writer(fh)
            w.writerow(["t_ns", "t_s", "message", *header])
            for t_ns, t_s, msg, row in _rows(samples, cols, header):
                w.writerow([t_ns, f"{t_s:.9f}", msg,
                            *("" if v is None or not math.isfinite(v) else repr(v)
                              for v in row)])
                n += 1
                if progress is not None and n % 1024 == 0:
                    progress(1024)
    except OSError as exc:
        raise RecordingError(f"{out}: cannot write: {exc.strerror}") from exc
    if progress is not None and n % 1024:
        progress(n % 1024)
    return n


def _parquet(out: Path, samples: Iterator[DecodedSample],
             cols: dict[str, list[tuple[str, str]]], header: list[str], units: dict[str, str],
             progress: Callable[[int], None] | None) -> int:
    try:
        import pyarrow as pa  # lazy: an optional extra (rigtwin[parquet])
        import pyarrow.parquet as pq  # lazy: as above
    except ImportError as exc:
        raise ConfigError("export to Parquet needs pyarrow: pip install 'rigtwin[parquet]'"
                          ) from exc
    fields = [pa.field("t_ns", pa.int64()), pa.field("t_s", pa.float64()),
              pa.field("message", pa.string())]
    fields += [pa.field(h, pa.float64(), metadata={"unit": units[h]}) for h in header]
    schema = pa.schema(fields)
    n = 0
    batch: list[list[Any]] = [[] for _ in range(3 + len(header))]

    def flush(writer: Any) -> None:
        writer.write_table(pa.Table.from_arrays(
            [pa.array(c, type=f.type) for c, f in zip(batch, fields, strict=True)],
            schema=schema))
        for c in batch:
            c.clear()

    try:
        with pq.ParquetWriter(str(out), schema) as writer:
            for t_ns, t_s, msg, row in _rows(samples, cols, header):
                batch[0].append(t_ns)
                batch[1].append(t_s)
                batch[2].append(msg)
                for i, v in enumerate(row):
                    batch[3 + i].append(v)
                n += 1
                if n % ROW_GROUP == 0:
                    flush(writer)
                if progress is not None and n % 1024 == 0:
                    progress(1024)
            if batch[0] or n == 0:
                flush(writer)
    except OSError as exc:
        raise RecordingError(f"{out}: cannot write: {exc.strerror}") from exc
    if progress is not None and n % 1024:
        progress(n % 1024)
    return n
