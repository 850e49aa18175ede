"""The sweep table on disk: Parquet (pyarrow) or CSV by suffix, streamed chunk by chunk, resumable.

Columns: ``case`` (the case number), the swept parameters, the metric columns, ``error`` ('' when
the case ran). CSV rows are flushed per chunk (floats written with ``repr``, so they read back
exactly); a hard kill loses at most a partial last line, dropped on resume. Parquet is written to
``<out>.partial`` and moved over ``out`` when the writer closes (also on an error or Ctrl-C), with
the rows of a resumed table copied first; a hard kill leaves ``out`` as it was.

Resuming reads the cases already in the table, checks their parameter values against the sweep's
own cases (a table of another sweep is refused) and reports them as done.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from twin.sweep.runner import CaseResult
from twin.sweep.spec import Case, SweepError

FORMATS = (".parquet", ".csv")


def table_format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise SweepError(f"{path}: unknown table format {path.suffix!r}; use .parquet or .csv")
    return suffix


def _pyarrow() -> tuple[ModuleType, ModuleType]:
    try:  # lazy: optional extra "sweep" (pyarrow); CSV needs nothing
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        raise SweepError("Parquet tables need pyarrow: pip install 'rigtwin[sweep]', or write "
                         "a .csv table") from None
    return pyarrow, pyarrow.parquet


def read_table(path: Path) -> dict[str, NDArray[Any]]:
    """A sweep table as columns (case order as written)."""
    if table_format(path) == ".csv":
        return _read_csv(path)
    _, pq = _pyarrow()
    try:
        t = pq.read_table(path)
    except (OSError, ValueError) as exc:
        raise SweepError(f"{path}: not a readable Parquet table: {exc}") from exc
    return {name: np.asarray(t.column(name).to_numpy(zero_copy_only=False))
            for name in t.column_names}


def _read_csv(path: Path) -> dict[str, NDArray[Any]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"{path}: cannot read the table: {exc}") from exc
    # A row is complete once its line ends: a kill mid-row leaves a last line without one.
    rows = list(csv.reader(io.StringIO(text[: text.rfind("\n") + 1])))
    if not rows:
        raise SweepError(f"{path}: empty table")
    head, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    out: dict[str, NDArray[Any]] = {}
    for k, name in enumerate(head):
        col = [r[k] for r in body]
        if name == "error":
            out[name] = np.array(col, dtype=object)
        elif name == "case":
            out[name] = np.array([int(v) for v in col], dtype=np.int64)
        else:
            out[name] = np.array([float(v) for v in col], dtype=float)
    return out


def done_cases(path: Path, header: Sequence[str], cases: Sequence[Case]) -> set[int]:
    """Cases already in the table at ``path``, checked against the sweep's cases."""
    old = read_table(path)
    if list(old) != list(header):
        raise SweepError(f"{path}: columns {', '.join(old)} are not this sweep's "
                         f"({', '.join(header)}); use --force to start over")
    done: set[int] = set()
    for pos, idx in enumerate(old["case"].tolist()):
        if not 0 <= idx < len(cases):
            raise SweepError(f"{path}: case {idx} is not a case of this sweep")
        for name, v in cases[idx].values:
            if float(old[name][pos]) != v:
                raise SweepError(f"{path}: case {idx} has {name} = {old[name][pos]!r}, this "
                                 f"sweep's is {v!r}; use --force to start over")
        done.add(idx)
    return done


class TableWriter:
    """Streams CaseResults into a table; a context manager, ``close()`` safe twice.

    ``resume``: keep the rows already at ``path`` (CSV: append; Parquet: copied first).
    """

    def __init__(self, path: Path, params: Sequence[str], metric_cols: Sequence[str],
                 resume: bool = False) -> None:
        self.path = path
        self.fmt = table_format(path)
        self.params = tuple(params)
        self.header = ("case", *params, *metric_cols, "error")
        self.rows_written = 0
        self._fh: TextIO | None = None
        self._csv: Any = None
        self._pq: Any = None
        self._schema: Any = None
        self._partial = path.with_name(path.name + ".partial")
        resumed = resume and path.exists()
        try:
            if self.fmt == ".csv":
                self._open_csv(resumed)
            else:
                self._open_parquet(resumed)
        except OSError as exc:
            raise SweepError(f"{path}: cannot write: {exc.strerror or exc}") from exc

    def _open_csv(self, resumed: bool) -> None:
        if resumed:
            _drop_partial_line(self.path)
            self._fh = self.path.open("a", newline="", encoding="utf-8")
            self._csv = csv.writer(self._fh)
        else:
            self._fh = self.path.open("w", newline="", encoding="utf-8")
            self._csv = csv.writer(self._fh)
            self._csv.writerow(self.header)
            self._fh.flush()

    def _open_parquet(self, resumed: bool) -> None:
        pa, pq = _pyarrow()
        fields = [pa.field("case", pa.int64())]
        fields += [pa.field(n, pa.float64()) for n in self.header[1:-1]]
        fields.append(pa.field("error", pa.string()))
        self._schema = pa.schema(fields)
        old = pq.read_table(self.path) if resumed else None
        self._pq = pq.ParquetWriter(self._partial, self._schema)
        if old is not None:
            self._pq.write_table(old.cast(self._schema))

    def write(self, results: Sequence[CaseResult]) -> None:
        if not results:
            return
        if self.fmt == ".csv":
            assert self._csv is not None and self._fh is not None
            for r in results:
                self._csv.writerow([r.index, *(repr(v) for _, v in r.values),
                                    *(repr(float(v)) for v in r.metrics), r.error])
            self._fh.flush()
        else:
            pa, _ = _pyarrow()
            cols: list[list[Any]] = [[r.index for r in results]]
            cols += [[r.values[k][1] for r in results] for k in range(len(self.params))]
            n_m = len(self.header) - 2 - len(self.params)
            cols += [[float(r.metrics[k]) for r in results] for k in range(n_m)]
            cols.append([r.error for r in results])
            self._pq.write_table(pa.Table.from_arrays(
                [pa.array(c, type=f.type) for c, f in zip(cols, self._schema, strict=True)],
                schema=self._schema))
        self.rows_written += len(results)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self._pq is not None:
            self._pq.close()
            self._pq = None
            os.replace(self._partial, self.path)

    def __enter__(self) -> TableWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _drop_partial_line(path: Path) -> None:
    """Cut a CSV after its last complete line (a kill may leave half a row)."""
    with path.open("rb+") as fh:
        data = fh.read()
        end = data.rfind(b"\n") + 1
        if end != len(data):
            fh.truncate(end)
