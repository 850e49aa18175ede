"""The PNG report: written, valid, complete with missing metrics, and drawing the run's data."""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from matplotlib.text import Text
from numpy.typing import NDArray

from tests.twin.views._dashboard_data import simulated_grid
from twin.analysis import testrun
from twin.analysis.comparison import Comparison, Crossing
from twin.analysis.testrun import TWIST_CHANNELS, MarkedEvent
from twin.errors import OutputError
from twin.views.report.sheet import PAGE_PX, build_figure, write_report

FloatArray = NDArray[np.float64]
FS_HZ = 2000.0
PRE_S = 0.3
DURATION_S = 2.0
RELEASE_T_NS = 5_000_000_000


def _comparison(lash_crossings: list[dict[str, Any]]) -> dict[str, Any]:
    """Shaped like twin.analysis.metrics's to_dict (the guide's issue-4 contract), plausible
    values."""
    side = {
        "half_cycle_t_s": [0.35, 0.70, 1.05, 1.40],
        "half_cycle_hz": [1.40, 1.43, 1.46, 1.41],
        "cycle_t_s": [0.7, 1.4],
        "cycle_damping_ratio": [0.12, 0.15],
        "mean_hz": 1.425,
        "mean_damping_ratio": 0.135,
    }
    sim = dict(side, half_cycle_hz=[1.44, 1.44, 1.45, 1.43], cycle_damping_ratio=[0.14, 0.14])
    lash_side = {
        "crossings": lash_crossings,
        "count": {"parking_pawl": 1, "final_drive": 2},
        "first_separation_t_s": 0.251,
        "double_sided": False,
    }
    return {
        "windows_s": [1.0, 1.4],
        "channels": {ch: {"nrmse": {"1.0": 0.05 + 0.01 * i, "1.4": 0.08 + 0.01 * i}}
                     for i, ch in enumerate(TWIST_CHANNELS)},
        "first_mode": {"model_hz": 1.439, "signal": "axle_left", "measured": side,
                       "simulated": sim},
        "axle_mode": {ch: {"measured": {"hz": 17.0, "damping_ratio": 0.05},
                           "simulated": {"hz": 17.2, "damping_ratio": 0.048},
                           "model_hz": 17.1} for ch in ("axle_left", "axle_right")},
        "lash": {"measured": lash_side, "simulated": dict(lash_side, crossings=[])},
    }


def _measured_crossings(run: testrun.TestRun) -> tuple[Crossing, ...]:
    assert run.comparison is not None and run.comparison.lash is not None
    assert run.comparison.lash.measured is not None
    return run.comparison.lash.measured.crossings


@pytest.fixture(scope="module")
def run() -> testrun.TestRun:
    return make_run()


def make_run() -> testrun.TestRun:
    """Experiment II simulated by the twin; 'measured' = 1.05 x simulated + known noise."""
    grid = simulated_grid(PRE_S, DURATION_S, FS_HZ, RELEASE_T_NS)
    system, setup, res, t_ns = grid.system, grid.setup, grid.result, grid.t_ns
    after, sim, gaps, impacts = grid.after, grid.simulated_rad, grid.gaps_m, grid.impacts
    rng = np.random.default_rng(4)
    n = grid.t_s.size
    meas: dict[str, np.ndarray] = {}
    for ch in TWIST_CHANNELS:
        m = np.empty(n)
        m[~after] = res.channels["twist_" + ch][0]
        m[after] = sim[ch][after]
        meas[ch] = 1.05 * m + rng.normal(0.0, 2e-5, n)
    crossings = [
        {"t_s": 0.26, "element": "parking_pawl", "kind": "separation", "side": 1},
        {"t_s": 0.27, "element": "final_drive", "kind": "separation", "side": 1},
        {"t_s": 0.47, "element": "final_drive", "kind": "contact", "side": 1},
    ]
    calibration = {"channels": {ch: {"channel": ch, "signal": f"{ch}_mV", "offset_mv": 1.5,
                                     "gain_mv_per_rad": 250.0, "source": "load step"}
                                for ch in TWIST_CHANNELS}}
    return testrun.TestRun(
        test_id="T-0042", experiment="mass-release-2", source="recordings/synthetic.mcap",
        model="rig", release_t_ns=RELEASE_T_NS, trigger_t_ns=RELEASE_T_NS - 12_000_000,
        t_ns=t_ns, measured_mv={ch: 250.0 * meas[ch] + 1.5 for ch in TWIST_CHANNELS},
        measured_rad=meas, simulated_rad=sim, gaps_m=gaps,
        lash_m={c.name: c.lash_m for c in system.clearances},
        accel_t_ns=t_ns, accel_measured={}, accel_simulated={}, impacts=impacts,
        events=(MarkedEvent(RELEASE_T_NS, "release"),
                MarkedEvent(RELEASE_T_NS + 800_000_000, "gaps", "3 frames lost")),
        calibration=calibration, comparison=Comparison.from_dict(_comparison(crossings)),
        setup={**setup.parameters, "solver": res.solver},
    )


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG signature"
    assert data[12:16] == b"IHDR"
    w, h = struct.unpack(">II", data[16:24])
    assert data[-8:-4] == b"IEND", "PNG is truncated"
    return w, h


def _axes(fig: Figure, label: str) -> Axes:
    found = [a for a in fig.axes if a.get_label() == label]
    assert len(found) == 1, f"axes {label!r}: {len(found)} found"
    return found[0]


def _x(line: Line2D) -> FloatArray:
    return np.asarray(line.get_xdata(), dtype=np.float64)


def _y(line: Line2D) -> FloatArray:
    return np.asarray(line.get_ydata(), dtype=np.float64)


def _line(ax: Axes, gid: str) -> Line2D:
    found = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(found) == 1, f"line {gid!r} in {ax.get_label()}: {len(found)} found"
    return found[0]


def test_png_written_with_the_page_size(run: testrun.TestRun, tmp_path: Path) -> None:
    out = write_report(tmp_path / "sub" / "report.png", run)
    assert out == tmp_path / "sub" / "report.png"
    w, h = _png_size(out)
    assert (w, h) == PAGE_PX
    assert (w, h) == (2475, 1752)  # A3 landscape at 150 dpi


def test_twist_lines_are_the_run_arrays_in_mrad(run: testrun.TestRun) -> None:
    fig = build_figure(run)
    for ch in TWIST_CHANNELS:
        for label in (f"twist:{ch}", f"zoom:{ch}"):
            ax = _axes(fig, label)
            m = _line(ax, f"measured:{ch}")
            s = _line(ax, f"simulated:{ch}")
            r = _line(ax, f"residual:{ch}")
            np.testing.assert_array_equal(_x(m), run.t_s)
            np.testing.assert_allclose(_y(m), run.measured_rad[ch] * 1e3, rtol=1e-12)
            np.testing.assert_allclose(_y(s), run.simulated_rad[ch] * 1e3, rtol=1e-12)
            np.testing.assert_allclose(_y(r), run.residual_rad(ch) * 1e3, rtol=1e-12,
                                       atol=1e-12)
        # the known perturbation shows in the residual: 5 % of the simulated twist
        after = run.t_s >= 0
        res = run.residual_rad(ch)[after]
        np.testing.assert_allclose(res, 0.05 * run.simulated_rad[ch][after], atol=1e-4)
    zoom = _axes(fig, "zoom:axle_left")
    assert zoom.get_xlim() == pytest.approx((-0.05, 0.6))
    # zoomed y limits follow the data inside the window, not the whole record
    y = run.measured_rad["axle_left"][(run.t_s >= -0.05) & (run.t_s <= 0.6)] * 1e3
    lo, hi = zoom.get_ylim()
    assert lo <= y.min() and hi >= y.max() and hi - lo < 1.5 * (y.max() - y.min())


def test_lash_band_is_the_dead_zone_and_impacts_sit_on_the_flanks(run: testrun.TestRun) -> None:
    fig = build_figure(run)
    for name, lash in run.lash_m.items():
        ax = _axes(fig, f"gap:{name}")
        bands = [p for p in ax.patches if p.get_gid() == f"lash_band:{name}"]
        assert len(bands) == 1
        band = bands[0]
        assert isinstance(band, Rectangle)
        # the contact law is k (x - s lash/2): open while |x| < lash/2
        assert band.get_y() == pytest.approx(-0.5 * lash * 1e3)
        assert band.get_y() + band.get_height() == pytest.approx(0.5 * lash * 1e3)
        np.testing.assert_allclose(_y(_line(ax, f"gap:{name}")), run.gaps_m[name] * 1e3)
        mine = [i for i in run.impacts if i.element == name]
        assert mine, f"the clunk run has impacts at {name}"
        imp = _line(ax, f"impacts:{name}")
        np.testing.assert_allclose(_x(imp),
                                   [(i.t_ns - run.release_t_ns) * 1e-9 for i in mine])
        np.testing.assert_allclose(_y(imp), [i.side * 0.5 * lash * 1e3 for i in mine])
    crossings = _measured_crossings(run)
    fd = _line(_axes(fig, "gap:final_drive"), "measured_crossings:final_drive")
    np.testing.assert_allclose(_x(fd), [c.t_s for c in crossings if c.element == "final_drive"])


def test_measured_crossings_marked_on_the_measured_traces(run: testrun.TestRun) -> None:
    fig = build_figure(run)
    ts = np.array([c.t_s for c in _measured_crossings(run)])
    for ch in TWIST_CHANNELS:
        marks = _line(_axes(fig, f"twist:{ch}"), f"crossings:{ch}")
        np.testing.assert_allclose(_x(marks), ts)
        expected = np.interp(ts, run.t_s, run.measured_rad[ch] * 1e3)
        np.testing.assert_allclose(_y(marks), expected)


def test_first_mode_points_are_the_comparison_values(run: testrun.TestRun) -> None:
    fig = build_figure(run)
    assert run.comparison is not None
    fm = run.comparison.first_mode
    hz_ax = _axes(fig, "first_mode_hz")
    zeta_ax = _axes(fig, "first_mode_damping")
    for side in ("measured", "simulated"):
        fit = getattr(fm, side)
        hz = _line(hz_ax, f"hz:{side}")
        np.testing.assert_allclose(_x(hz), fit.half_cycle_t_s)
        np.testing.assert_allclose(_y(hz), fit.half_cycle_hz)
        z = _line(zeta_ax, f"damping:{side}")
        np.testing.assert_allclose(_x(z), fit.cycle_t_s)
        np.testing.assert_allclose(_y(z), np.array(fit.cycle_damping_ratio) * 100)
    np.testing.assert_allclose(_y(_line(hz_ax, "model_hz")), [1.439, 1.439])


def test_table_shows_the_nrmse_and_modes(run: testrun.TestRun) -> None:
    fig = build_figure(run)
    texts = _all_text(fig)
    # NRMSE of the right axle over 1.4 s is 0.09 -> "9.0 %"; axle mode 17.00 Hz (5.0 %)
    assert "9.0 %" in texts and "17.00 (5.0 %)" in texts and "17.20 (4.8 %)" in texts
    assert "T-0042" in texts and "Experiment II" in texts and "load step" in texts
    assert "20.0 / 20.0 kg" in texts


def _all_text(fig: Figure) -> str:
    texts = [t.get_text() for t in fig.findobj(Text)]
    for ax in fig.axes:
        for table in ax.tables:
            texts += [cell.get_text().get_text() for cell in table.get_celld().values()]
    return "\n".join(texts)


def _nan_metrics(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _nan_metrics(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_nan_metrics(v) for v in d]
    if isinstance(d, float):
        return math.nan
    return d


@pytest.mark.parametrize("case", ["empty", "nan", "none_values", "missing_channel", "no_samples"])
def test_renders_with_missing_metrics_and_data(
    run: testrun.TestRun, tmp_path: Path, case: str
) -> None:
    if case == "empty":
        bad = dataclasses.replace(run, comparison=None, calibration={}, setup={}, impacts=(),
                                  trigger_t_ns=None, lash_m={})
    elif case == "nan":
        assert run.comparison is not None
        bad = dataclasses.replace(
            run, comparison=Comparison.from_dict(_nan_metrics(run.comparison.to_dict())))
    elif case == "none_values":
        c = _comparison([])
        c["first_mode"] = {"model_hz": None, "signal": None,
                           "measured": {"half_cycle_hz": [None, None], "mean_hz": None},
                           "simulated": None}
        c["lash"] = {"measured": {"crossings": [], "count": {}, "first_separation_t_s": None,
                                  "double_sided": None}, "simulated": None}
        c["channels"] = {"axle_left": {"nrmse": {"1.0": None}}}
        c["axle_mode"] = None
        bad = dataclasses.replace(run, comparison=Comparison.from_dict(c))
    elif case == "no_samples":
        empty = np.zeros(0)
        bad = dataclasses.replace(
            run, t_ns=np.zeros(0, dtype=np.int64),
            measured_rad={ch: empty for ch in TWIST_CHANNELS},
            simulated_rad={ch: empty for ch in TWIST_CHANNELS}, gaps_m={}, comparison=None)
    else:
        meas = dict(run.measured_rad)
        del meas["axle_right"]
        sim = dict(run.simulated_rad, output_shaft=np.full(run.t_ns.size, np.nan))
        bad = dataclasses.replace(run, measured_rad=meas, simulated_rad=sim,
                                  gaps_m={"parking_pawl": run.gaps_m["parking_pawl"]})
    out = write_report(tmp_path / "r.png", bad)
    assert _png_size(out) == PAGE_PX
    fig = build_figure(bad)
    texts = _all_text(fig)
    if case != "missing_channel":
        assert "n/a" in texts
    else:
        right = _axes(fig, "twist:axle_right")
        assert not [ln for ln in right.get_lines() if ln.get_gid() == "measured:axle_right"]
        assert "no measured data" in texts


def test_unwritable_path_names_the_file(run: testrun.TestRun, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="file"):
        write_report(blocker / "report.png", run)


def test_half_cycles_across_a_lash_passage_are_hollow_and_off_the_range(
    run: testrun.TestRun,
) -> None:
    c = _comparison([])
    m = c["first_mode"]["measured"]
    m["half_cycle_hz"] = [7.0, 1.43, 1.46, 1.41]  # the first spans a lash passage
    m["half_cycle_in_lash"] = [True, False, False, False]
    fig = build_figure(dataclasses.replace(run, comparison=Comparison.from_dict(c)))
    hz_ax = _axes(fig, "first_mode_hz")
    np.testing.assert_allclose(_y(_line(hz_ax, "hz:measured")), m["half_cycle_hz"])
    hollow = _line(hz_ax, "hz:measured:lash")
    np.testing.assert_allclose(_x(hollow), [0.35])
    assert hollow.get_markerfacecolor() == "white"
    # the joining line skips it, and the axis range is set by the lash-free estimates
    assert np.isnan(_y(_line(hz_ax, "hz:measured:line"))[0])
    lo, hi = hz_ax.get_ylim()
    assert hi < 2.0 and lo < 1.40
    edge = [ln for ln in hz_ax.get_lines() if ln.get_gid() == "off_scale"]
    assert len(edge) == 1 and _x(edge[0])[0] == pytest.approx(0.35)
    assert _y(edge[0])[0] == pytest.approx(hi)
    # cycle 1 spans half cycles 1..3, so it is flagged too; cycle 2 (half cycles 2..4) is not
    np.testing.assert_allclose(_x(_line(_axes(fig, "first_mode_damping"),
                                        "damping:measured:lash")), [0.7])


def test_record_starts_shortly_before_the_simulation(run: testrun.TestRun) -> None:
    fig = build_figure(run)
    lo, hi = _axes(fig, "twist:axle_left").get_xlim()
    assert lo == pytest.approx(-0.25) and hi == pytest.approx(run.t_s[-1])
    # a twin run from the start of the record (rocking) shows all of it
    sim = {ch: np.where(np.isfinite(v), v, 0.0) for ch, v in run.simulated_rad.items()}
    fig = build_figure(dataclasses.replace(run, simulated_rad=sim))
    assert _axes(fig, "twist:axle_left").get_xlim()[0] == pytest.approx(run.t_s[0])


def test_no_lash_crossing_reads_none(run: testrun.TestRun) -> None:
    c = _comparison([])
    for side in ("measured", "simulated"):
        c["lash"][side].update(count={"parking_pawl": 0, "final_drive": 0},
                               first_separation_t_s=None)
    texts = _all_text(build_figure(dataclasses.replace(run, comparison=Comparison.from_dict(c),
                                                       impacts=())))
    assert "measured crossings: none" in texts and "simulated impacts: none" in texts
    lash_block = next(t for t in texts.split("\n\n") if "Lash crossings" in t)
    assert "parking pawl        none            none" in lash_block
    assert "first separation    none            none" in lash_block
