"""Running a sweep: chunks of cases on local processes or an existing Dask cluster.

The unit of work is a chunk of cases (:class:`ChunkTask`), run by the top-level (spawn-safe,
picklable) :func:`run_chunk`: it builds the base model once per chunk, each distinct set of
parameter-file values once, and takes every exact solver from the factorisation cache
(:mod:`twin.solvers.cache`), so a case costs its integration and its metrics. A case that fails
(no unique equilibrium, contact chatter, a parameter out of range) gives a row with NaN metrics
and the error text instead of stopping the sweep.

Executors are registered by name in :data:`EXECUTORS`: ``local`` (in this process for one
worker, else a :class:`concurrent.futures.ProcessPoolExecutor`) and ``dask`` (the same tasks on a
``distributed`` scheduler given by address or scheduler file). Both yield the chunks' results in
submission order, so the table is the same whichever runs it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twin.errors import RigtwinError
from twin.experiments.registry import (
    DRIVING_EXPERIMENTS,
    build_experiment,
    build_experiment_hinted,
    run_driving_experiment,
)
from twin.model.system import System
from twin.solvers import cache
from twin.solvers.integrate import Inputs, solve
from twin.sweep.apply import ModelSource, apply_scales, split
from twin.sweep.metrics import (
    CLUNK_MASS,
    METRICS,
    MetricContext,
    check_metrics,
    clunk_clearance,
    metric_columns,
    separated,
)
from twin.sweep.sampling import kernel_metrics, run_case
from twin.sweep.spec import Case, SweepError
from twin.sweep.threshold import Bracket, bisect_threshold

NAN = float("nan")
State = tuple[int, ...]


@dataclass(frozen=True)
class SweepConfig:
    """What every case of a sweep shares."""

    experiment: str
    model: str = "rig"
    params_path: str | None = None
    dt_s: float = 5e-4
    metrics: tuple[str, ...] = tuple(METRICS)
    threshold_m_per_s: float = 0.01
    clunk_clearance: str | None = None
    bracket: Bracket = field(default_factory=Bracket)
    # Find the events on this grid and read the peaks in windows on the peak_dt_s grid
    # (twin.sweep.sampling); None: one run on the dt_s grid, the peaks read on it.
    coarse_dt_s: float | None = 0.01
    peak_dt_s: float = 2e-5
    # Where it applies, compute the metrics in the compiled kernel's peaks mode
    # (twin.sweep.sampling.kernel_metrics: exact peaks, no windows); False: the windows above.
    kernel_peaks: bool = True

    @property
    def driving(self) -> bool:
        return self.experiment in DRIVING_EXPERIMENTS


@dataclass(frozen=True)
class ChunkTask:
    config: SweepConfig
    cases: tuple[Case, ...]


@dataclass(frozen=True)
class CaseResult:
    """One row of the table: the case, its metric columns (in order) and an error ('' if none)."""

    index: int
    values: tuple[tuple[str, float], ...]
    metrics: tuple[float, ...]
    error: str


def columns(config: SweepConfig) -> tuple[str, ...]:
    """The metric columns of a sweep (builds the base model once; SweepError if refused)."""
    check_metrics(config.metrics)
    if CLUNK_MASS in config.metrics and config.driving:
        raise SweepError(f"metric {CLUNK_MASS} is for the rig's mass-release experiments")
    with ModelSource(_model(config), config.params_path) as src:
        clunk_clearance(src.base, config.clunk_clearance)
        return metric_columns(src.base, config.metrics)


def check_case(config: SweepConfig, values: dict[str, float]) -> None:
    """Build one case's model and experiment without running it, so an unknown parameter name
    or a refused value stops the sweep before it starts (SweepError naming it)."""
    scales, keys, exp = split(values)
    if config.driving:
        if scales:
            raise SweepError(f"{config.experiment}: scales ({', '.join(scales)}) are for the "
                             "rig experiments; sweep the parameter-file keys instead")
        return  # the driving event checks its options when it runs
    try:
        with ModelSource(_model(config), config.params_path) as src:
            build_experiment(config.experiment, apply_scales(src.system(keys), scales), **exp)
    except SweepError:
        raise
    except RigtwinError as exc:
        raise SweepError(f"case {values}: {exc}") from exc


def _model(config: SweepConfig) -> str:
    return "at-powertrain" if config.driving else config.model


def run_chunk(task: ChunkTask) -> list[CaseResult]:
    """Run one chunk of cases (top level: picklable for process pools and Dask workers)."""
    cfg = task.config
    out = []
    with ModelSource(_model(cfg), cfg.params_path) as src:
        n_cols = len(metric_columns(src.base, cfg.metrics))
        hint: list[State | None] = [None]  # the previous case's equilibrium state
        for case in task.cases:
            try:
                row = _run_case(cfg, src, case.as_dict(), hint)
                err = ""
            except (RigtwinError, ArithmeticError, ValueError) as exc:
                row, err = (NAN,) * n_cols, f"{type(exc).__name__}: {exc}"
            out.append(CaseResult(case.index, case.values, row, err))
    return out


def _run_case(cfg: SweepConfig, src: ModelSource, values: dict[str, float],
              hint: list[State | None]) -> tuple[float, ...]:
    scales, keys, exp = split(values)
    if cfg.driving:
        if scales:
            raise SweepError(f"{cfg.experiment}: scales ({', '.join(scales)}) are for the rig "
                             "experiments; sweep the parameter-file keys instead")
        path = src.write_params(keys) if keys else (
            None if src.params_path is None else Path(src.params_path))
        res = run_driving_experiment(cfg.experiment, "baseline", path, **exp)
        sim = res.sim
        system = res.setup.system
        inputs: Inputs | None = None  # state-dependent torques: no schedule to evaluate
    else:
        system = apply_scales(src.system(keys), scales)
        setup = build_experiment_hinted(cfg.experiment, system, hint[0], **exp)
        hint[0] = setup.state0
        inputs = setup.to_inputs()
    ctx = MetricContext(system, inputs, cfg.threshold_m_per_s,
                        clunk_clearance=cfg.clunk_clearance)
    fast = None if cfg.driving or not cfg.kernel_peaks else kernel_metrics(
        system, setup, cfg.dt_s, cfg.coarse_dt_s, ctx,
        tuple(m for m in cfg.metrics if m != CLUNK_MASS))
    if fast is None and not cfg.driving:
        sim = run_case(system, setup, cfg.dt_s, cfg.coarse_dt_s, ctx, cfg.peak_dt_s,
                       metrics=cfg.metrics)
    row: list[float] = []
    for name in cfg.metrics:
        if name == CLUNK_MASS:
            row.append(_clunk_mass(cfg, system, exp, ctx))
        elif fast is not None:
            row += fast[name]
        else:
            row += METRICS[name].compute(sim, ctx)
    return tuple(row)


_CLUNK_MEMO: dict[tuple[object, ...], float] = {}  # per process: the threshold ignores the mass
_CLUNK_MEMO_MAX = 4096


def _clunk_mass(cfg: SweepConfig, system: System, exp: dict[str, Any], ctx: MetricContext
                ) -> float:
    """Bisection over the mass on both bars, the case's other values held."""
    name = clunk_clearance(system, ctx.clunk_clearance)
    others = {k: v for k, v in exp.items() if k not in ("mass_left_kg", "mass_right_kg")}
    key = (cache.system_key(system), cfg.experiment, cfg.dt_s, cfg.bracket, name,
           tuple(sorted(others.items())))
    if key in _CLUNK_MEMO:
        return _CLUNK_MEMO[key]

    def separates(m: float) -> bool:
        setup = build_experiment(cfg.experiment, system, mass_left_kg=m, mass_right_kg=m,
                                 **others)
        # Events only: they do not depend on the output grid, so the coarse one will do.
        return separated(solve(system, setup, dt_s=max(cfg.dt_s, cfg.coarse_dt_s or 0.0)), name)

    found = bisect_threshold(separates, cfg.bracket)
    if len(_CLUNK_MEMO) >= _CLUNK_MEMO_MAX:
        _CLUNK_MEMO.clear()
    _CLUNK_MEMO[key] = NAN if found is None else found.mass_kg
    return _CLUNK_MEMO[key]


def clunk_mass_kg(cfg: SweepConfig, values: dict[str, float] | None = None) -> float:
    """The clunk threshold of one case (NaN when the bracket does not hold it)."""
    with ModelSource(_model(cfg), cfg.params_path) as src:
        scales, keys, exp = split(values or {})
        system = apply_scales(src.system(keys), scales)
        ctx = MetricContext(system, None, clunk_clearance=cfg.clunk_clearance)
        return _clunk_mass(cfg, system, exp, ctx)


# --- executors ----------------------------------------------------------------------------

Executor = Callable[[list[ChunkTask], int, str | None], Iterator[list[CaseResult]]]


def _local(tasks: list[ChunkTask], workers: int, _address: str | None
           ) -> Iterator[list[CaseResult]]:
    if workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            yield run_chunk(t)
        return
    # One BLAS thread per worker: the matrices are 10-20 wide, threads only contend.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_chunk, t) for t in tasks]
        try:
            for f in futures:
                yield f.result()
        finally:
            for f in futures:
                f.cancel()


def _dask(tasks: list[ChunkTask], _workers: int, address: str | None
          ) -> Iterator[list[CaseResult]]:
    try:  # lazy: optional extra "dask" (distributed)
        import distributed
    except ImportError:
        raise SweepError("--dask needs the optional extra 'dask': pip install 'rigtwin[dask]'"
                         ) from None
    if not address:
        raise SweepError("--dask needs a scheduler address (tcp://host:port) or scheduler file")
    kw: dict[str, Any] = ({"scheduler_file": address} if os.path.isfile(address)
                          else {"address": address})
    try:
        client = distributed.Client(timeout="10s", set_as_default=False, **kw)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"--dask {address}: cannot connect to the scheduler: {exc}") from exc
    with client:
        futures = client.map(run_chunk, tasks, pure=False)
        try:
            for f in futures:
                yield f.result()
        finally:
            client.cancel(futures)


EXECUTORS: dict[str, Executor] = {"local": _local, "dask": _dask}


def run_tasks(tasks: list[ChunkTask], *, workers: int = 1, dask: str | None = None
              ) -> Iterator[list[CaseResult]]:
    """Results of each chunk, in order, from the local processes or the Dask cluster."""
    name = "dask" if dask is not None else "local"
    return EXECUTORS[name](tasks, workers, dask)


def default_chunk_size(n_cases: int, workers: int) -> int:
    """About 8 chunks per worker (load balance, frequent progress), 4..256 cases each."""
    return max(4, min(256, math.ceil(n_cases / max(8 * workers, 1))))
