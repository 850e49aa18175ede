"""The dashboard as a person sees it: Rerun's web viewer in headless Chromium.

The .rrd is the shipped experiment-II recording replayed against the twin. It is served on
127.0.0.1 (CORS file server + ``rerun --serve-web --bind 127.0.0.1``), Chromium opens the viewer
page (WebGL on SwiftShader) and the test polls screenshots over the DevTools protocol until each
of the three twist views shows both series' colours drawn across the plot -- long lines, not
just the legend swatches. The same is checked for a live stream (``LiveDashboard(web=True)``).
The last screenshots are kept as artifacts (``$RIGTWIN_ARTIFACTS``, default
``build/artifacts/``).
"""

from __future__ import annotations

import io
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg
from numpy.typing import NDArray

from tests.twin.views._chromium import Chromium, find_chromium
from tests.twin.views._dashboard_data import rerun_analytics_off
from twin.analysis.measured import load_measured
from twin.analysis.replay import run_against_twin
from twin.analysis.testrun import TWIST_CHANNELS
from twin.analysis.testrun import TestRun as Run  # not 'Test*': pytest would collect it
from twin.views import webviewer
from twin.views.dashboard import MEASURED_RGB, SIMULATED_RGB, LiveDashboard, write_rrd

REPO = Path(__file__).resolve().parents[3]
WIDTH, HEIGHT = 1600, 1000
LEFT_COLUMN = 3.0 / 5.0  # blueprint(): Horizontal(column_shares=[3, 2]), twist views on the left
DATA_TIMEOUT_S = 75.0
MIN_PIXELS = 150
MIN_SPAN = 0.5  # of the view's width: a plotted line, not a legend dot


def _skip_reason() -> str | None:
    if find_chromium() is None:
        return "chromium not installed (apt-get install chromium fonts-dejavu-core)"
    try:
        webviewer.rerun_binary()
    except webviewer.ViewerError as exc:
        return str(exc)
    return None


pytestmark = pytest.mark.skipif(_skip_reason() is not None, reason=_skip_reason() or "")


@pytest.fixture()
def rerun_env(tmp_path: Path) -> Iterator[None]:
    env = rerun_analytics_off(tmp_path / "rerun-home", webviewer.rerun_binary())
    with pytest.MonkeyPatch.context() as mp:
        for k, v in env.items():
            mp.setenv(k, v)
        yield


def _mask(img: NDArray[np.uint8], rgb: tuple[int, int, int], tol: int = 28) -> NDArray[np.bool_]:
    diff = np.abs(img[..., :3].astype(np.int16) - np.array(rgb, dtype=np.int16))
    return np.asarray((diff <= tol).all(axis=-1), dtype=np.bool_)


def view_regions(width: int, height: int) -> list[tuple[slice, slice]]:
    """(rows, cols) inside each of the three stacked twist views, clear of their tab bars."""
    top, bottom = 40, height - 40  # rerun's top bar; the collapsed time panel
    h = (bottom - top) / 3.0
    cols = slice(int(0.03 * width), int((LEFT_COLUMN - 0.03) * width))
    return [(slice(int(top + i * h + 30), int(top + (i + 1) * h - 12)), cols) for i in range(3)]


def lines_drawn(img: NDArray[np.uint8]) -> list[dict[str, tuple[int, float]]]:
    """Per view and series: (matching pixels, fraction of the view's width they span)."""
    out = []
    for rows, cols in view_regions(img.shape[1], img.shape[0]):
        region = img[rows, cols]
        found = {}
        for name, rgb in (("measured", MEASURED_RGB), ("simulated", SIMULATED_RGB)):
            m = _mask(region, rgb)
            xs = np.flatnonzero(m.any(axis=0))
            span = (xs[-1] - xs[0]) / region.shape[1] if xs.size else 0.0
            found[name] = (int(m.sum()), float(span))
        out.append(found)
    return out


def _all_drawn(found: list[dict[str, tuple[int, float]]]) -> bool:
    return all(n >= MIN_PIXELS and span >= MIN_SPAN for view in found for n, span in view.values())


def _decode(png: bytes) -> NDArray[np.uint8]:
    arr = mpimg.imread(io.BytesIO(png), format="png")
    return np.asarray(np.round(arr * 255.0), dtype=np.uint8)


def _keep(png_path: Path, name: str) -> Path:
    dest = Path(os.environ.get("RIGTWIN_ARTIFACTS") or REPO / "build" / "artifacts")
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / name
    shutil.copyfile(png_path, out)
    return out


def test_detector_rejects_legend_only_and_finds_lines() -> None:
    # Independent of the browser: a synthetic frame with legend dots only, then with lines.
    img = np.full((HEIGHT, WIDTH, 3), 255, dtype=np.uint8)
    for rows, cols in view_regions(WIDTH, HEIGHT):
        r0, c1 = rows.start + 10, cols.stop - 40
        img[r0:r0 + 9, c1:c1 + 9] = MEASURED_RGB
        img[r0 + 20:r0 + 29, c1:c1 + 9] = SIMULATED_RGB
    assert not _all_drawn(lines_drawn(img))
    for rows, cols in view_regions(WIDTH, HEIGHT):
        mid = (rows.start + rows.stop) // 2
        img[mid:mid + 2, cols.start + 5:cols.stop - 5] = MEASURED_RGB
        img[mid + 20:mid + 22, cols.start + 5:cols.stop - 5] = SIMULATED_RGB
    assert _all_drawn(lines_drawn(img))


@dataclass
class Seen:
    img: NDArray[np.uint8]
    found: list[dict[str, tuple[int, float]]]
    waited_s: float
    errors: list[str]


def _watch(page: Chromium, shot: Path, t0: float) -> Seen:
    """Poll screenshots until every twist view shows both lines (or the time is up)."""
    while True:
        png = page.screenshot_png()
        shot.write_bytes(png)
        img = _decode(png)
        found = lines_drawn(img)
        waited = time.monotonic() - t0
        if _all_drawn(found) or waited > DATA_TIMEOUT_S:
            return Seen(img, found, waited, list(page.console_errors))
        time.sleep(0.5)


def _check(seen: Seen, shot: Path, name: str) -> None:
    kept = _keep(shot, name)
    print(f"\n{name}: lines drawn after {seen.waited_s:.1f} s; screenshot {kept}; "
          f"(pixels, width span) per view {seen.found}")
    assert seen.img.shape[:2] == (HEIGHT, WIDTH)
    assert _all_drawn(seen.found), (
        f"after {seen.waited_s:.0f} s not every twist view shows both lines "
        f"(pixels, width span) per view: {seen.found}; screenshot: {kept}; "
        f"page errors: {seen.errors}")


@pytest.fixture(scope="module")
def run() -> Run:
    return run_against_twin(load_measured(REPO / "recordings" / "mass-release-2.mcap"))


def test_web_viewer_draws_measured_and_simulated_in_each_view(
        rerun_env: None, run: Run, tmp_path: Path) -> None:
    rrd = write_rrd(tmp_path / "dashboard.rrd", run)
    shot = tmp_path / "dashboard.png"
    with webviewer.serve_rrd(rrd) as viewer, \
            Chromium(str(find_chromium()), tmp_path / "chromium-profile", WIDTH, HEIGHT) as page:
        assert viewer.url is not None and viewer.url.startswith("http://127.0.0.1:")
        assert "renderer=webgl" in viewer.url
        t0 = time.monotonic()
        page.navigate(viewer.url)
        seen = _watch(page, shot, t0)
    _check(seen, shot, "dashboard-web-viewer.png")


def test_live_stream_reaches_the_web_viewer(rerun_env: None, run: Run, tmp_path: Path) -> None:
    """rigtwin live --web: the gRPC proxy on 127.0.0.1 feeds the browser while logging."""
    shot = tmp_path / "live.png"
    step = 40  # 20 ms batches as the online twin produces them, pumped as fast as possible
    with LiveDashboard(web=True, spawn=False) as dash, \
            Chromium(str(find_chromium()), tmp_path / "chromium-profile", WIDTH, HEIGHT) as page:
        assert dash.url is not None and dash.url.startswith("http://127.0.0.1:")
        t0 = time.monotonic()
        page.navigate(dash.url)
        dash.set_lash(run.lash_m)
        dash.log_event(run.release_t_ns, "release")
        for a in range(0, run.t_ns.size, step):
            sl = slice(a, a + step)
            meas = {ch: run.measured_rad[ch][sl] for ch in TWIST_CHANNELS}
            dash.log_measured(run.t_ns[sl], meas, {ch: run.measured_mv[ch][sl] for ch in meas})
            dash.log_simulated(run.t_ns[sl], {ch: run.simulated_rad[ch][sl] for ch in meas},
                               {c: g[sl] for c, g in run.gaps_m.items()}, measured_rad=meas)
        dash.flush()
        seen = _watch(page, shot, t0)
    _check(seen, shot, "dashboard-live-web-viewer.png")
