"""One sweep end to end: cases minus those already in the table, chunks, executor, table."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from twin.sweep.runner import (
    ChunkTask,
    SweepConfig,
    check_case,
    columns,
    default_chunk_size,
    run_tasks,
)
from twin.sweep.spec import Case, chunks
from twin.sweep.table import TableWriter, done_cases


@dataclass(frozen=True)
class SweepSummary:
    cases: int  # in the sweep
    skipped: int  # already in the table (resume)
    ran: int
    failed: int  # rows with an error
    wall_s: float


def run_sweep(config: SweepConfig, cases: Sequence[Case], out: Path, *, workers: int = 1,
              dask: str | None = None, chunk_size: int | None = None, resume: bool = False,
              progress: Callable[[int], None] | None = None) -> SweepSummary:
    """Run the cases not yet in ``out`` and stream their rows into it.

    ``progress(n)`` is called with the number of cases finished since the last call.
    """
    t0 = time.perf_counter()
    metric_cols = columns(config)
    if cases:
        check_case(config, cases[0].as_dict())
    params = [name for name, _ in cases[0].values] if cases else []
    header = ("case", *params, *metric_cols, "error")
    done = done_cases(out, header, cases) if resume and out.exists() else set()
    todo = [c for c in cases if c.index not in done]
    n_workers = 1 if dask is None else 8
    size = chunk_size or default_chunk_size(len(todo), max(workers, n_workers))
    tasks = [ChunkTask(config, ch) for ch in chunks(todo, size)] if todo else []
    failed = 0
    with TableWriter(out, params, metric_cols, resume=resume) as table:
        for results in run_tasks(tasks, workers=workers, dask=dask):
            table.write(results)
            failed += sum(1 for r in results if r.error)
            if progress is not None:
                progress(len(results))
    return SweepSummary(len(cases), len(done), len(todo), failed, time.perf_counter() - t0)
