"""The dashboard's look: timeline names, series colours, view titles and the default blueprint."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import rerun.blueprint as rrb

from twin.analysis.testrun import ACCEL_SIGNALS, TWIST_CHANNELS

RECORDED_TIMELINE = "recorded_time"
RELEASE_TIMELINE = "since_release"

#: Series colours (RGB), the same in every view: blue measured, orange simulated.
MEASURED_RGB = (30, 160, 255)
SIMULATED_RGB = (255, 130, 0)
RESIDUAL_RGB = (220, 60, 220)
LASH_RGB = (150, 150, 150)
IMPACT_RGB = (255, 50, 50)
EVENT_RGB = (40, 40, 40)
#: The raw-mV view (three measured signals) uses one hue per signal.
SIGNAL_RGB = ((60, 200, 120), (240, 210, 40), (170, 120, 255))

CHANNEL_TITLES = {"axle_left": "Left axle", "axle_right": "Right axle",
                  "output_shaft": "Output shaft"}
ACCEL_TITLES = {"bar_left_m_per_s2": "Left bar accel", "bar_right_m_per_s2": "Right bar accel",
                "pinion_tangential_m_per_s2": "Pinion tangential accel"}
CLEARANCE_TITLES = {"parking_pawl": "Parking pawl", "final_drive": "Final drive"}


def _title(name: str, titles: Mapping[str, str]) -> str:
    return titles.get(name, name.replace("_", " ").capitalize())


def blueprint(*, timeline: str = RELEASE_TIMELINE,
              clearances: tuple[str, ...] = ("parking_pawl", "final_drive"),
              play_state: Literal["paused", "following", "playing"] = "paused") -> rrb.Blueprint:
    """The default layout: three twist views on the left, gaps, signals and summary on the right.

    Each twist view overlays measured and simulated (a second tab holds the residual); the
    right column has one gap view per clearance with its lash band and impacts, a tab per
    accelerometer (measured and simulated overlaid) and one with the raw mV, and the summary
    beside the event log. ``timeline`` is shown first; ``play_state`` "following" suits live.
    """
    twist = []
    for ch in TWIST_CHANNELS:
        title = _title(ch, CHANNEL_TITLES)
        twist.append(rrb.Tabs(
            rrb.TimeSeriesView(
                name=f"{title} twist (rad)", origin="/",
                contents=[f"/measured/{ch}", f"/simulated/{ch}", f"/events/marks/{ch}"],
                plot_legend=rrb.PlotLegend(corner="RightTop"),
            ),
            rrb.TimeSeriesView(name=f"{title} residual (rad)", origin="/",
                               contents=[f"/residual/{ch}"]),
            active_tab=0,
        ))
    gaps = [
        rrb.TimeSeriesView(
            name=f"{_title(c, CLEARANCE_TITLES)} gap x (m), lash band",
            origin="/", contents=[f"/gaps/{c}/**", f"/impacts/{c}"],
            plot_legend=rrb.PlotLegend(visible=False),  # small view; the title names the lines
        )
        for c in clearances
    ]
    accel = [
        rrb.TimeSeriesView(name=f"{_title(sig, ACCEL_TITLES)} (m/s²)", origin="/",
                           contents=[f"/accel/measured/{sig}", f"/accel/simulated/{sig}"])
        for sig in ACCEL_SIGNALS
    ]
    signals = rrb.Tabs(*accel, rrb.TimeSeriesView(name="Bridges (mV)", origin="/measured_mv"))
    text = rrb.Tabs(rrb.TextDocumentView(name="Summary", origin="/summary"),
                    rrb.TextLogView(name="Events", origin="/events"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*twist),
            rrb.Vertical(rrb.Vertical(*gaps), signals, text, row_shares=[2.4, 1.3, 1.3]),
            column_shares=[3.0, 2.0],
        ),
        rrb.TimePanel(timeline=timeline, state="collapsed", play_state=play_state),
        collapse_panels=True,
    )
