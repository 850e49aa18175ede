"""Run the twin against one recording and write what ``rigtwin replay`` writes beside it.

The typed entry point of a replay (``rigtwin replay``, ``rigtwin demo``): a
:class:`ReplayRequest` names the recording, the outputs and the twin's set-up;
:func:`replay_to_files` checks every output before the (slow) run, runs
:func:`twin.analysis.replay.run_against_twin` and writes the JSON summary, the Rerun dashboard
(``rrd``), the PNG report and the MCAP copy with the simulated channels (``write_sim``).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from daq.outputs import check_output, claimed_output
from daq.schema import Event
from twin.analysis.calibration import SensorMap, load_sensor_map
from twin.analysis.measured import TestWindow, load_measured
from twin.analysis.replay import pick_exact_backend, run_against_twin
from twin.analysis.rigfile import load_rig
from twin.analysis.testrun import TWIST_CHANNELS, TestRun
from twin.analysis.testsheet import TestFacts, load_sheet
from twin.errors import MeasurementError


@dataclass(frozen=True)
class ReplayRequest:
    """One replay. An output given as True goes beside the recording (``REC.rrd``,
    ``REC.report.png``, ``REC.sim.mcap``), or into ``out_dir`` when given; None is not
    written; the summary always is (default ``REC.summary.json``)."""

    recording: Path
    rrd: Path | bool | None = None
    report: Path | bool | None = None
    write_sim: Path | bool | None = None
    summary: Path | None = None
    calibration: Path | None = None  # gauge calibration file; None: gains from the load step
    save_calibration: Path | None = None
    model: str = "rig"
    params: Path | None = None
    solver: str = "exact"
    #: the exact solver's loop (run_against_twin); None: pick_exact_backend from the test's
    #: experiment and ``series`` (how many tests this process replays)
    exact_backend: str | None = None
    series: int = 1
    #: the recording's events when the caller read them already (find_tests), else None
    events: tuple[Event, ...] | None = field(default=None, repr=False, compare=False)
    allow_gaps: bool = False  # run across gaps in the analysis window (they are marked)
    force: bool = False  # replace existing outputs
    out_dir: Path | None = None  # where default-named outputs go; None: beside the recording
    dbc: Path | None = None  # decodes a CAN log (an MCAP carries its decoded signals)
    rig: Path | None = None  # rig file; None: the shipped rig
    facts: TestFacts | None = None  # masses, arm, experiment given on the command line
    sheet: Path | None = None  # test sheet CSV with a row for the recording
    #: one test of a recording holding several (twin.analysis.measured.find_tests): its
    #: outputs are named ``REC.<index, 3 digits>.summary.json`` etc.
    test: TestWindow | None = None

    @property
    def stem(self) -> str:
        """What the default-named outputs start with: ``REC`` or ``REC.007``."""
        rec = self.recording
        return rec.stem if self.test is None else f"{rec.stem}.{self.test.index:03d}"

    def outputs(self) -> dict[str, Path]:
        """Every file this replay writes, by the option that names it."""
        rec = self.recording
        base = rec.parent if self.out_dir is None else Path(self.out_dir)
        outs = {"summary": self.summary or base / (self.stem + ".summary.json")}
        for what, value, suffix in (("--rrd", self.rrd, ".rrd"),
                                    ("--report", self.report, ".report.png"),
                                    ("--write-sim", self.write_sim, ".sim.mcap")):
            path = _default_named(base, self.stem, value, suffix)
            if path is not None:
                outs[what] = path
        if self.save_calibration:
            outs["--save-calibration"] = Path(self.save_calibration)
        return outs


@dataclass(frozen=True)
class ReplayResult:
    run: TestRun
    summary: dict[str, Any]  # what went into the summary file (JSON-ready)
    written: dict[str, Path]  # "summary", "calibration", "rrd", "report", "sim" -> path


def _default_named(base: Path, stem: str, value: Path | bool | None,
                   suffix: str) -> Path | None:
    if value is None or value is False:
        return None
    if value is True:
        return base / (stem + suffix)
    return value


def _jsonable(x: Any) -> Any:
    """NaN and inf become null; numpy scalars and arrays become plain Python."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def sim_channels(run: TestRun) -> list[Any]:
    """The /twin/* channels added by ``--write-sim``: twist measured (rad) and simulated, gaps."""
    from daq.mcapcopy import ExtraChannel  # lazy, as in replay_to_files

    post = np.flatnonzero(np.isfinite(run.simulated_rad[TWIST_CHANNELS[0]]))

    def rows(kind: str) -> Iterator[tuple[int, dict[str, Any]]]:
        for i in post:
            t = int(run.t_ns[i])
            d: dict[str, Any] = {"timestamp_ns": t}
            if kind == "gaps":
                d.update({f"{k}_m": float(v[i]) for k, v in run.gaps_m.items()})
            else:
                src = run.measured_rad if kind == "measured" else run.simulated_rad
                d.update({f"twist_{c}_rad": float(src[c][i]) for c in TWIST_CHANNELS})
                if kind == "residual":
                    d.update({f"twist_{c}_rad": float(run.residual_rad(c)[i])
                              for c in TWIST_CHANNELS})
            yield t, d

    def schema(kind: str, fields: list[str], unit: str) -> dict[str, Any]:
        props: dict[str, Any] = {"timestamp_ns": {"type": "integer",
                                                  "description": "measured sample time, ns"}}
        props.update({f: {"type": "number", "description": unit} for f in fields})
        return {"title": f"rigtwin.twin.{kind}", "type": "object", "properties": props,
                "required": ["timestamp_ns", *fields]}

    twist = [f"twist_{c}_rad" for c in TWIST_CHANNELS]
    gaps = [f"{k}_m" for k in run.gaps_m]
    return [
        ExtraChannel(f"/twin/{kind}", f"rigtwin.twin.{kind}", schema(kind, fields, unit),
                     rows(kind))
        for kind, fields, unit in (("measured", twist, "rad"), ("simulated", twist, "rad"),
                                   ("residual", twist, "rad"), ("gaps", gaps, "m"))
    ]


def replay_to_files(request: ReplayRequest,
                    warn: Callable[[str], None] | None = None) -> ReplayResult:
    """Run the twin against ``request.recording`` and write the outputs.

    ``warn`` is told about gaps the run crosses (with ``allow_gaps``); raises DaqError or
    TwinError (an output that exists or cannot be made, a gap without ``allow_gaps``, ...)
    before anything is written when it can.
    """
    req = request
    rec = req.recording
    force = req.force
    outs = req.outputs()
    inputs = [p for p in (rec, req.calibration, req.params, req.dbc, req.rig, req.sheet)
              if p is not None]
    for what, path in outs.items():  # all of them before the (slow) run
        check_output(path, force=force, inputs=inputs, what=what)
    sensor_map = load_sensor_map(req.calibration) if req.calibration else None
    t0 = time.perf_counter()
    rig = load_rig(req.rig) if req.rig else None
    facts = req.facts or TestFacts()
    if req.sheet is not None:  # the command line fills in over the sheet
        facts = facts.merged(load_sheet(req.sheet, rec))
    if req.test is None:
        measured = load_measured(rec, rig=rig, facts=facts, dbc=req.dbc, events=req.events)
    else:
        t = req.test
        measured = load_measured(rec, rig=rig, facts=facts, dbc=req.dbc, pre_s=t.pre_s,
                                 post_s=t.post_s, release_ns=t.release_ns, events=t.events)
    if measured.gaps:
        release_ns = measured.release_t_ns
        listed = "; ".join(g.format(release_ns) for g in measured.gaps[:3]) + \
            (f"; and {len(measured.gaps) - 3} more" if len(measured.gaps) > 3 else "")
        if not req.allow_gaps:
            raise MeasurementError(
                f"{rec}: {len(measured.gaps)} gap(s) in the analysis window, the comparison "
                f"would be wrong there: {listed} (times from the release); "
                "--allow-gaps runs anyway and marks them")
        if warn is not None:
            warn(f"{rec}: running across {len(measured.gaps)} gap(s): {listed}")
    run = run_against_twin(measured, model=req.model, params_path=req.params,
                           sensor_map=sensor_map, solver=req.solver,
                           exact_backend=req.exact_backend or pick_exact_backend(
                               measured.experiment, req.series),
                           gauges=dict(rig.gauges) if rig is not None else None)
    written: dict[str, Path] = {}
    summary = _jsonable(run.summary())
    summary["gaps"] = [g.to_json() for g in measured.gaps]
    if req.test is not None:
        summary["test_index"] = req.test.index  # which of the recording's tests, from 1
    summary["replay_wall_s"] = time.perf_counter() - t0

    def claim(what: str) -> Any:
        return claimed_output(outs[what], force=force, inputs=inputs, what=what)

    with claim("summary") as out:
        out.write_text(json.dumps(summary, indent=2) + "\n")
    written["summary"] = out
    if req.save_calibration:
        with claim("--save-calibration") as cal:
            SensorMap.from_dict(run.calibration).save(cal)
        written["calibration"] = cal
    if "--rrd" in outs:
        from twin.views.dashboard import write_rrd  # lazy: Rerun only when asked for

        with claim("--rrd") as rrd:
            written["rrd"] = write_rrd(rrd, run)
    if "--report" in outs:
        from twin.views.report.sheet import write_report  # lazy: matplotlib only when asked

        with claim("--report") as png:
            written["report"] = write_report(png, run)
    if "--write-sim" in outs:
        from daq.mcapcopy import copy_with_channels  # lazy, as the other optional outputs

        meta = {"rigtwin.twin": {
            "model": run.model,
            "calibration": json.dumps(_jsonable(run.calibration)),
            "setup": json.dumps(_jsonable(run.setup)),
            "release_t_ns": str(run.release_t_ns),
        }}
        with claim("--write-sim") as sim:
            written["sim"] = copy_with_channels(rec, sim, sim_channels(run), metadata=meta)
    return ReplayResult(run, summary, written)
