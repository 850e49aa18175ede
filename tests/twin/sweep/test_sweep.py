"""Sweeps end to end: parameter names, metrics, the clunk threshold, tables and resuming."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from twin.experiments.registry import build_experiment
from twin.powertrain.models import get_model
from twin.solvers.integrate import solve
from twin.sweep.driver import run_sweep
from twin.sweep.metrics import METRICS, MetricContext, separated
from twin.sweep.runner import ChunkTask, SweepConfig, clunk_mass_kg, run_chunk
from twin.sweep.spec import Case, SweepError, build_cases, parse_range
from twin.sweep.table import read_table
from twin.sweep.threshold import Bracket, bisect_threshold

GRID = ("mass_kg=8,16", "lash_scale.parking_pawl=0.5,1,2", "duration_s=0.8")
CONFIG = SweepConfig("mass-release-2")


def _cases(grid: tuple[str, ...] = GRID) -> list[Case]:
    return build_cases([parse_range(g) for g in grid])


def _equal(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert list(a) == list(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The reference table: every case in this process, in one go."""
    out = tmp_path_factory.mktemp("sweep") / "full.csv"
    summary = run_sweep(CONFIG, _cases(), out, chunk_size=2)
    assert (summary.cases, summary.ran, summary.failed) == (6, 6, 0)
    return read_table(out)


def test_the_table_holds_the_cases_and_the_clunk(full: dict[str, Any]) -> None:
    assert full["case"].tolist() == list(range(6))
    assert full["mass_kg"].tolist() == [8.0] * 3 + [16.0] * 3
    # 8 kg stays below the clunk, 16 kg separates the pawl (rig-facts: 5 kg no, 20 kg clunk)
    assert full["clunk"].tolist() == [0.0] * 3 + [1.0] * 3
    assert np.all(np.isnan(full["first_separation_t_s"][:3]))
    assert np.all(full["impacts"][3:] > 0) and np.all(full["impacts"][:3] == 0)
    assert np.all(full["contact_energy_j"] == 0.0)  # the rig's contacts have no damping
    assert set(full) >= {"peak_twist_axle_left_rad", "peak_pinion_acceleration_rad_per_s2"}


def test_a_file_key_and_a_named_scale_are_the_same_change() -> None:
    lash = get_model("rig").clearance("parking_pawl").lash_m
    by_key = Case(0, (("clearance.parking_pawl_lash_m", 2 * lash), ("mass_kg", 16.0),
                      ("duration_s", 0.8)))
    by_scale = Case(1, (("lash_scale.parking_pawl", 2.0), ("mass_kg", 16.0),
                        ("duration_s", 0.8)))
    a, b = run_chunk(ChunkTask(CONFIG, (by_key, by_scale)))
    assert a.error == b.error == ""
    assert a.metrics == b.metrics  # two code paths (file loader, System scale), one model


def test_peak_pinion_acceleration_matches_differences_of_the_speed() -> None:
    system = get_model("rig")
    setup = build_experiment("mass-release-1", system, duration_s=0.3)
    dt = 1e-5
    r = solve(system, setup, dt_s=dt)
    (peak,) = METRICS["peak_pinion_acceleration"].compute(
        r, MetricContext(system, setup.to_inputs()))
    om = r.omega_rad_per_s[system.dof("fd_pinion")]
    fd = np.abs(np.gradient(om, dt)).max()
    # central differences err by ~(w dt)^2/6 of the mode carrying the peak: well below 1 %
    assert peak == pytest.approx(fd, rel=0.01)


def test_impact_threshold_counts_only_closing_speeds_at_or_above_it() -> None:
    system = get_model("rig")
    setup = build_experiment("mass-release-2", system, duration_s=0.8)
    r = solve(system, setup)
    speeds = sorted(abs(i.rel_velocity_m_per_s) for i in r.impacts)
    assert len(speeds) > 2
    for thr, n in ((0.0, len(speeds)), (speeds[1], len(speeds) - 1), (speeds[-1] * 2, 0)):
        (count,) = METRICS["impacts"].compute(r, MetricContext(system, None, thr))
        assert count == n


def test_clunk_threshold_by_bisection_is_bracketed_by_direct_runs() -> None:
    system = get_model("rig")
    bracket = Bracket(5.0, 20.0, 0.02)
    cfg = SweepConfig("mass-release-2", bracket=bracket)

    def run(m: float, solver: str = "exact", duration_s: float = 3.0) -> Any:
        s = build_experiment("mass-release-2", system, mass_left_kg=m, mass_right_kg=m,
                             duration_s=duration_s)
        if solver == "exact":
            return solve(system, s)
        return solve(system, s, solver=solver, max_step_s=5e-3, rtol=1e-8, atol=1e-12)

    thr = bisect_threshold(lambda m: separated(run(m), "parking_pawl"), bracket)
    assert thr is not None and 0 < thr.above_kg - thr.below_kg <= bracket.tol_kg
    assert clunk_mass_kg(cfg) == thr.mass_kg
    assert not separated(run(thr.below_kg), "parking_pawl")
    assert separated(run(thr.above_kg), "parking_pawl")
    assert 5.0 < thr.mass_kg < 20.0  # the paper: 5 kg no clunk, 20 kg clunk
    # an independent reference either side (LSODA, events as terminal crossings); the first
    # separation of a threshold case falls at ~0.32 s, the first mode's half period
    assert not separated(run(thr.below_kg - 0.3, "lsoda", 0.34), "parking_pawl")
    assert separated(run(thr.above_kg + 0.3, "lsoda", 0.34), "parking_pawl")


def test_a_failing_case_is_a_row_with_its_error(tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    s = run_sweep(CONFIG, _cases(("damping_scale=1,-1", "duration_s=0.2")), out)
    t = read_table(out)
    assert s.failed == 1 and t["error"][0] == "" and "damping_scale" in t["error"][1]
    assert np.isnan(t["impacts"][1]) and not np.isnan(t["impacts"][0])


def test_an_unknown_parameter_stops_the_sweep_before_it_runs(tmp_path: Path) -> None:
    for grid, what in ((("foo_kg=1,2",), "foo_kg"), (("clearance.nope=1,2",), "clearance.nope"),
                       (("lash_scale.nope=1,2",), "nope")):
        with pytest.raises(SweepError, match=what):
            run_sweep(CONFIG, _cases(grid), tmp_path / "x.csv")


def test_a_csv_cut_mid_row_resumes_to_the_full_table(tmp_path: Path,
                                                     full: dict[str, Any]) -> None:
    out = tmp_path / "cut.csv"
    run_sweep(CONFIG, _cases()[:3], out, chunk_size=2)  # cases 0-2 of the same sweep
    text = out.read_bytes()
    out.write_bytes(text[: len(text) - 7])  # a kill in the middle of the last row
    s = run_sweep(CONFIG, _cases(), out, chunk_size=2, resume=True)
    assert (s.skipped, s.ran) == (2, 4)
    _equal(read_table(out), full)


def test_an_interrupted_parquet_sweep_resumes_to_the_full_table(tmp_path: Path,
                                                                full: dict[str, Any]) -> None:
    out = tmp_path / "map.parquet"

    def stop(_n: int) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(CONFIG, _cases(), out, chunk_size=2, progress=stop)
    assert read_table(out)["case"].tolist() == [0, 1]  # the chunk written before Ctrl-C
    s = run_sweep(CONFIG, _cases(), out, chunk_size=2, resume=True)
    assert (s.skipped, s.ran) == (2, 4)
    got = read_table(out)
    got["error"] = got["error"].astype(object)
    _equal(got, full)


def test_resuming_another_sweeps_table_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "other.csv"
    run_sweep(CONFIG, _cases(("mass_kg=8,9", "duration_s=0.2")), out)
    shutil.copy(out, tmp_path / "keep.csv")
    with pytest.raises(SweepError, match="mass_kg"):
        run_sweep(CONFIG, _cases(("mass_kg=8,10", "duration_s=0.2")), out, resume=True)
    assert out.read_bytes() == (tmp_path / "keep.csv").read_bytes()


def test_the_driving_event_sweeps_its_options_and_refuses_scales(tmp_path: Path) -> None:
    cfg = SweepConfig("at-clunk", metrics=("impacts", "peak_twist"))
    out = tmp_path / "drive.csv"
    run_sweep(cfg, _cases(("duration_s=0.2",)), out)
    t = read_table(out)
    assert t["error"][0] == "" and np.isfinite(t["peak_twist_axle_left_rad"][0])
    with pytest.raises(SweepError, match="scales"):
        run_sweep(cfg, _cases(("lash_scale=2", "duration_s=0.2")), tmp_path / "no.csv")


def test_dask_without_the_extra_is_a_one_line_error(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if not installed
    with pytest.raises(SweepError, match="optional extra 'dask'"):
        run_sweep(CONFIG, _cases(("mass_kg=8", "duration_s=0.2")), tmp_path / "d.csv",
                  dask="tcp://127.0.0.1:1")
