"""The Rerun dashboard read back from the .rrd: entities, timestamps, residual, blueprint, live."""

from __future__ import annotations

import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from tests.twin.views._dashboard_data import RELEASE_T_NS, rerun_analytics_off, synthetic_run
from twin.analysis.measured import load_measured
from twin.analysis.replay import run_against_twin
from twin.analysis.testrun import TWIST_CHANNELS
from twin.analysis.testrun import TestRun as Run  # not 'Test*': pytest would collect it
from twin.views import webviewer
from twin.views.dashboard import (
    ACCEL_TITLES,
    MEASURED_RGB,
    RECORDED_TIMELINE,
    RELEASE_TIMELINE,
    RESIDUAL_RGB,
    SIMULATED_RGB,
    DashboardError,
    LiveDashboard,
    summary_markdown,
    write_rrd,
)

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module", autouse=True)
def _rerun_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    env = rerun_analytics_off(tmp_path_factory.mktemp("rerun-home"), webviewer.rerun_binary())
    with pytest.MonkeyPatch.context() as mp:
        for k, v in env.items():
            mp.setenv(k, v)
        yield


@dataclass
class Series:
    recorded_ns: np.ndarray
    release_ns: np.ndarray | None
    values: np.ndarray


def _rgb(packed: int) -> tuple[int, int, int]:
    return ((packed >> 24) & 0xFF, (packed >> 16) & 0xFF, (packed >> 8) & 0xFF)


def read_rrd(path: Path) -> tuple[dict[str, Series], dict[str, dict[str, Any]], list[Any]]:
    """Time series, static components per entity, and the rows of /events, from the file."""
    parts: dict[str, list[tuple[np.ndarray, np.ndarray | None, np.ndarray]]] = {}
    static: dict[str, dict[str, Any]] = {}
    events: list[Any] = []
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if chunk.is_static:
            static.setdefault(chunk.entity_path, {}).update(
                {n: rb.column(n).to_pylist() for n in names[1:]})
            continue
        rec = rb.column(RECORDED_TIMELINE).cast(pa.int64()).to_numpy()
        rel = (rb.column(RELEASE_TIMELINE).cast(pa.int64()).to_numpy()
               if RELEASE_TIMELINE in names else None)
        if "Scalars:scalars" in names:
            vals = np.array([v[0] for v in rb.column("Scalars:scalars").to_pylist()])
            parts.setdefault(chunk.entity_path, []).append((rec, rel, vals))
        if "TextLog:text" in names:
            texts = [t[0] for t in rb.column("TextLog:text").to_pylist()]
            events += list(zip(rec.tolist(), texts, strict=True))
    series = {}
    for ent, ps in parts.items():
        rec = np.concatenate([p[0] for p in ps])
        order = np.argsort(rec, kind="stable")
        rels = [p[1] for p in ps]
        rel = np.concatenate(rels)[order] if all(r is not None for r in rels) else None  # type: ignore[arg-type]
        series[ent] = Series(rec[order], rel, np.concatenate([p[2] for p in ps])[order])
    return series, static, sorted(events)


@pytest.fixture(scope="module")
def run() -> Run:
    return synthetic_run()


@pytest.fixture(scope="module")
def rrd(run: Run, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_rrd(tmp_path_factory.mktemp("dash") / "sub" / "test.rrd", run)


@pytest.fixture(scope="module")
def content(rrd: Path) -> tuple[dict[str, Series], dict[str, dict[str, Any]], list[Any]]:
    return read_rrd(rrd)


def test_all_entities_written(run: Run, content: Any) -> None:
    series, static, events = content
    expected = {f"/{k}/{ch}" for k in ("measured", "simulated", "residual", "measured_mv")
                for ch in TWIST_CHANNELS}
    for c in run.lash_m:
        expected |= {f"/gaps/{c}", f"/gaps/{c}/lash_upper", f"/gaps/{c}/lash_lower",
                     f"/impacts/{c}"}
    expected |= {f"/accel/measured/{s}" for s in run.accel_measured}
    assert expected <= set(series), sorted(expected - set(series))
    assert "/summary" in static
    assert len(events) == len(run.events)


def test_measured_on_both_timelines(run: Run, content: Any) -> None:
    series = content[0]
    for ch in TWIST_CHANNELS:
        s = series[f"/measured/{ch}"]
        np.testing.assert_array_equal(s.recorded_ns, run.t_ns)
        assert s.release_ns is not None
        np.testing.assert_array_equal(s.release_ns, run.t_ns - run.release_t_ns)
        np.testing.assert_array_equal(s.values, run.measured_rad[ch])
        mv = series[f"/measured_mv/{ch}"]
        np.testing.assert_array_equal(mv.recorded_ns, run.t_ns)
        np.testing.assert_array_equal(mv.values, run.measured_mv[ch])


def test_simulated_shares_the_measured_timestamps(run: Run, content: Any) -> None:
    series = content[0]
    after = run.t_ns >= RELEASE_T_NS
    for ch in TWIST_CHANNELS:
        sim = series[f"/simulated/{ch}"]
        meas = series[f"/measured/{ch}"]
        # every simulated sample sits on a measured timestamp; all post-release ones are there
        assert np.isin(sim.recorded_ns, meas.recorded_ns).all()
        np.testing.assert_array_equal(sim.recorded_ns, run.t_ns[after])
        np.testing.assert_array_equal(sim.values, run.simulated_rad[ch][after])
        assert np.isfinite(sim.values).all()


def test_residual_is_measured_minus_simulated(content: Any) -> None:
    series = content[0]
    for ch in TWIST_CHANNELS:
        meas, sim, res = (series[f"/{k}/{ch}"] for k in ("measured", "simulated", "residual"))
        np.testing.assert_array_equal(res.recorded_ns, sim.recorded_ns)
        m_at = meas.values[np.searchsorted(meas.recorded_ns, res.recorded_ns)]
        np.testing.assert_allclose(res.values, m_at - sim.values, rtol=0, atol=1e-15)
        assert np.abs(res.values).max() > 1e-4  # the 8 % gain difference is visible


def test_series_colours_and_names(content: Any) -> None:
    static = content[1]
    for ch in TWIST_CHANNELS:
        m, s = static[f"/measured/{ch}"], static[f"/simulated/{ch}"]
        assert _rgb(m["SeriesLines:colors"][0][0]) == MEASURED_RGB
        assert _rgb(s["SeriesLines:colors"][0][0]) == SIMULATED_RGB
        assert _rgb(static[f"/residual/{ch}"]["SeriesLines:colors"][0][0]) == RESIDUAL_RGB
        assert m["SeriesLines:names"][0] == [f"measured {ch}"]
        assert s["SeriesLines:names"][0] == [f"simulated {ch}"]
    assert len({MEASURED_RGB, SIMULATED_RGB, RESIDUAL_RGB}) == 3


def test_gaps_lash_band_and_impacts(run: Run, content: Any) -> None:
    series = content[0]
    assert run.impacts, "experiment II must cross the lash"
    for c, lash in run.lash_m.items():
        g = series[f"/gaps/{c}"]
        after = np.isfinite(run.gaps_m[c])
        np.testing.assert_array_equal(g.values, run.gaps_m[c][after])
        np.testing.assert_array_equal(series[f"/gaps/{c}/lash_upper"].values, [lash / 2] * 2)
        np.testing.assert_array_equal(series[f"/gaps/{c}/lash_lower"].values, [-lash / 2] * 2)
        mine = sorted((i.t_ns, i.side) for i in run.impacts if i.element == c)
        imp = series[f"/impacts/{c}"]
        np.testing.assert_array_equal(imp.recorded_ns, [t for t, _ in mine])
        np.testing.assert_allclose(imp.values, [s * lash / 2 for _, s in mine], rtol=1e-15)


def test_events_logged_and_marked(run: Run, content: Any) -> None:
    series, _, events = content
    assert [t for t, _ in events] == sorted(e.t_ns for e in run.events)
    texts = " | ".join(x for _, x in events)
    assert "release: bar accelerometer onset" in texts and "gaps: 3 frames lost" in texts
    marks = series["/events/marks/axle_left"]
    np.testing.assert_array_equal(marks.recorded_ns, [run.trigger_t_ns, run.release_t_ns])


def test_blueprint_stored_with_the_views(rrd: Path) -> None:
    reader = RrdReader(rrd)
    (bp,) = reader.blueprints()
    assert bp.application_id == reader.recordings()[0].application_id == "rigtwin"
    views: dict[str, tuple[str, str]] = {}
    contents: dict[str, list[str]] = {}
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        path = chunk.entity_path
        if "ViewBlueprint:display_name" in rb.schema.names:
            views[path] = (rb.column("ViewBlueprint:display_name").to_pylist()[0][0],
                           rb.column("ViewBlueprint:class_identifier").to_pylist()[0][0])
        if "ViewContents:query" in rb.schema.names:
            contents[path.removesuffix("/ViewContents")] = rb.column(
                "ViewContents:query").to_pylist()[0]
    by_name = {name: (kind, contents.get(path, [])) for path, (name, kind) in views.items()}
    for ch, title in (("axle_left", "Left axle"), ("axle_right", "Right axle"),
                      ("output_shaft", "Output shaft")):
        kind, query = by_name[f"{title} twist (rad)"]
        assert kind == "TimeSeries"
        assert f"/measured/{ch}" in query and f"/simulated/{ch}" in query
        assert by_name[f"{title} residual (rad)"][1] == [f"/residual/{ch}"]
    assert by_name["Summary"][0] == "TextDocument"
    for sig, title in ACCEL_TITLES.items():
        kind, query = by_name[f"{title} (m/s²)"]
        assert kind == "TimeSeries"
        assert query == [f"/accel/measured/{sig}", f"/accel/simulated/{sig}"]
    assert by_name["Bridges (mV)"][0] == "TimeSeries"
    gap_views = [n for n in by_name if "gap" in n]
    assert len(gap_views) == 2


def test_summary_text_carries_the_run_numbers(run: Run, content: Any) -> None:
    text = content[1]["/summary"]["TextDocument:text"][0][0]
    assert text == summary_markdown(run)
    assert "T-0007" in text and "left 20 kg, right 20 kg" in text
    assert run.comparison is not None and run.comparison.first_mode is not None
    for ch, m in run.comparison.channels.items():
        row = next(line for line in text.splitlines() if line.startswith(f"| {ch} |")
                   and "load step" not in line)
        assert row == f"| {ch} | {m.nrmse['1.0']:.3f} | {m.nrmse['1.4']:.3f} |"
    assert f"{run.comparison.first_mode.model_hz:.4g} Hz" in text
    assert f"Simulated impacts: {len(run.impacts)}" in text


@pytest.fixture(scope="module")
def recorded_run() -> Run:
    """The shipped experiment-II recording replayed against the twin (H-compare's pipeline)."""
    return run_against_twin(load_measured(REPO / "recordings" / "mass-release-2.mcap"))


def test_recorded_test_round_trip(recorded_run: Run, tmp_path: Path) -> None:
    run = recorded_run
    series, static, events = read_rrd(write_rrd(tmp_path / "rec.rrd", run))
    for ch in TWIST_CHANNELS:
        meas, sim, res = (series[f"/{k}/{ch}"] for k in ("measured", "simulated", "residual"))
        np.testing.assert_array_equal(meas.recorded_ns, run.t_ns)
        np.testing.assert_array_equal(meas.values, run.measured_rad[ch])
        live = np.isfinite(run.simulated_rad[ch])
        assert live.sum() > 0.5 * run.t_ns.size
        np.testing.assert_array_equal(sim.recorded_ns, run.t_ns[live])
        np.testing.assert_array_equal(res.recorded_ns, sim.recorded_ns)
        m_at = meas.values[np.searchsorted(meas.recorded_ns, res.recorded_ns)]
        np.testing.assert_allclose(res.values, m_at - sim.values, rtol=0, atol=1e-15)
    for sig, v in run.accel_simulated.items():
        acc = series[f"/accel/simulated/{sig}"]
        np.testing.assert_array_equal(acc.values, v[np.isfinite(v)])
    assert series["/events/marks/axle_left"].recorded_ns.tolist() == sorted(
        e.t_ns for e in run.events if e.kind in ("trigger", "release"))
    assert len(events) == len(run.events)
    text = static["/summary"]["TextDocument:text"][0][0]
    assert run.comparison is not None
    for ch, m in run.comparison.channels.items():
        assert f"| {ch} | {m.nrmse['1.0']:.3f} | {m.nrmse['1.4']:.3f} |" in text
    impacts = sum(len(series[f"/impacts/{c}"].values) for c in run.lash_m
                  if f"/impacts/{c}" in series)
    assert impacts == len(run.impacts) == len(run.summary()["simulated_impacts"])


def test_summary_survives_missing_metrics(run: Run) -> None:
    bare = replace(run, comparison=None, calibration={}, setup={})
    text = summary_markdown(bare)
    assert "NRMSE" not in text and "T-0007" in text


def test_mismatched_array_is_named(run: Run, tmp_path: Path) -> None:
    bad = replace(run, simulated_rad={**run.simulated_rad, "axle_right": np.zeros(5)})
    with pytest.raises(DashboardError, match="simulated axle_right"):
        write_rrd(tmp_path / "bad.rrd", bad)


@pytest.mark.parametrize("flush_interval_s", [0.0, 0.1, None],
                         ids=["flush-each", "flush-0.1s", "twist-each-rest-every-5th"])
def test_live_dashboard_to_rrd(run: Run, tmp_path: Path, flush_interval_s: float | None
                               ) -> None:
    out = tmp_path / "live.rrd"
    # None: flushed by the caller, as rigtwin live does: the twist and gap series every
    # batch, the raw mV (and the rest) every fifth
    dash = LiveDashboard(rrd_path=out, spawn=False,
                         flush_interval_s=1e9 if flush_interval_s is None else flush_interval_s)
    assert dash.url is None
    dash.set_lash(run.lash_m)
    rel_i = int(np.searchsorted(run.t_ns, run.release_t_ns))
    step = 40  # 20 ms batches, as the online twin hands them over
    # One set of buffers refilled for every batch, as a live reader would: the dashboard
    # must not keep references into them.
    t_buf = np.empty(step, dtype=np.int64)
    buf = {k: np.empty(step) for k in ("m", "mv", "s", "g0", "g1")}
    dash.log_event(run.release_t_ns, "release", "bar onset")
    for a in range(0, run.t_ns.size, step):
        n = min(step, run.t_ns.size - a)
        t_buf[:n] = run.t_ns[a:a + n]
        meas, mv, sim_b = {}, {}, {}
        for ch in TWIST_CHANNELS:
            meas[ch] = run.measured_rad[ch][a:a + n].copy()
            mv[ch] = run.measured_mv[ch][a:a + n].copy()
            sim_b[ch] = run.simulated_rad[ch][a:a + n].copy()
        buf["m"][:n] = meas["axle_left"]
        meas["axle_left"] = buf["m"][:n]
        dash.log_measured(t_buf[:n], meas, mv)
        if a + step > rel_i:
            gaps = {}
            for c, key in zip(run.gaps_m, ("g0", "g1"), strict=True):
                buf[key][:n] = run.gaps_m[c][a:a + n]
                gaps[c] = buf[key][:n]
            dash.log_simulated(t_buf[:n], sim_b, gaps, measured_rad=meas)
        if flush_interval_s is None:
            dash.flush(None if (a // step) % 5 == 4 else
                       ("measured", "simulated", "residual", "gaps"))
        t_buf[:] = -1  # scribble: anything still referenced would be corrupted
        for b in buf.values():
            b[:] = np.nan
    imp = run.impacts[0]
    dash.log_impact(imp.t_ns, imp.element, imp.side, imp.rel_velocity_m_per_s)
    dash.log_summary("# live test\n")
    with dash:
        pass
    dash.close()  # second close is a no-op
    with pytest.raises(DashboardError, match="closed"):
        dash.log_event(1, "stop")
    series, static, events = read_rrd(out)
    after = run.t_ns >= run.release_t_ns
    for ch in TWIST_CHANNELS:
        m_s, sim, res = (series[f"/{k}/{ch}"] for k in ("measured", "simulated", "residual"))
        np.testing.assert_array_equal(m_s.recorded_ns, run.t_ns)
        np.testing.assert_array_equal(m_s.values, run.measured_rad[ch])
        np.testing.assert_array_equal(sim.recorded_ns, run.t_ns[after])
        assert sim.release_ns is not None
        np.testing.assert_array_equal(sim.release_ns, run.t_ns[after] - run.release_t_ns)
        np.testing.assert_allclose(res.values, m_s.values[after] - sim.values, atol=1e-15)
        mv_s = series[f"/measured_mv/{ch}"]
        np.testing.assert_array_equal(mv_s.recorded_ns, run.t_ns)
        np.testing.assert_array_equal(mv_s.values, run.measured_mv[ch])
    lash = run.lash_m[imp.element]
    np.testing.assert_array_equal(series[f"/impacts/{imp.element}"].values, [imp.side * lash / 2])
    band = series[f"/gaps/{imp.element}/lash_upper"]
    assert band.recorded_ns[0] == run.t_ns[rel_i] and band.recorded_ns[-1] == run.t_ns[-1]
    assert static["/summary"]["TextDocument:text"] == [["# live test\n"]]
    assert events[0] == (run.release_t_ns, "release: bar onset")
    assert events[1][0] == imp.t_ns and events[1][1].startswith(f"impact: {imp.element}")
    assert RrdReader(out).blueprints(), "live blueprint missing from the file"


def _listening_addresses(port: int) -> set[str]:
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:
                found.add(addr)
    return found


def test_live_web_viewer_listens_on_loopback_only() -> None:
    with LiveDashboard(web=True, spawn=False) as dash:
        assert dash.url is not None and dash.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(dash.url, timeout=10) as r:
            assert b"<html" in r.read(4096).lower()
        dash.log_event(1_000, "trigger")
        viewer = dash._viewer
        assert viewer is not None and viewer.grpc_url is not None
        for url in (dash.url, viewer.grpc_url):
            port = int(url.split("127.0.0.1:")[1].split("/")[0])
            assert _listening_addresses(port) == {"0100007F"}, url
        pid = viewer.pid
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()


def test_rrd_file_server_serves_only_that_file(rrd: Path) -> None:
    with webviewer.FileServer(rrd) as files:
        with urllib.request.urlopen(files.url, timeout=10) as r:
            assert r.headers["Access-Control-Allow-Origin"] == "*"
            assert r.read() == rrd.read_bytes()
        other = files.url.rsplit("/", 1)[0] + "/"
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(other, timeout=10)
        assert err.value.code == 404
