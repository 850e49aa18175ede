"""The Rerun dashboard of a test: measured and simulated twist overlaid, gaps, accelerations.

The only package importing :mod:`rerun`. :func:`write_rrd` (:mod:`.rrd`) turns a finished
:class:`~twin.analysis.testrun.TestRun` into an ``.rrd`` (columns sent with ``send_columns``, the
default :func:`blueprint` stored in the file); :class:`LiveDashboard` (:mod:`.live`) logs the same
entities while a test runs, to a spawned native viewer, a web viewer bound to 127.0.0.1
(:mod:`twin.views.webviewer`) and/or an ``.rrd`` file. Both write through
:class:`~twin.views.dashboard.entities.EntityLogger`; :mod:`.layout` holds the colours, titles
and the blueprint, :mod:`.summary` the markdown of the summary panel.

Entities (``<ch>`` in :data:`~twin.analysis.testrun.TWIST_CHANNELS`, values in SI units: rad, m,
m/s^2)::

    /measured/<ch>  /simulated/<ch>  /residual/<ch>     twist (residual = measured - simulated)
    /measured_mv/<ch>                                   raw bridge output, mV
    /gaps/<clearance>  /gaps/<clearance>/lash_{upper,lower}   x and the flank positions +-lash/2
    /impacts/<clearance>                                closing contacts, marked on the flank
    /events  /events/marks/<ch>                         trigger, release, ... (log + plot marks)
    /accel/measured/<signal>  /accel/simulated/<signal>
    /summary                                            markdown summary of the test

Timelines: ``recorded_time`` (the recording's clock, ``t_ns``) and ``since_release`` (duration
from the release, so a test can be scrubbed relative to the drop; live it starts once the release
is known). Simulated samples are logged only where the model runs (after the release), on the
measured timestamps.
"""

from __future__ import annotations

from twin.errors import OutputError

try:  # checked once, before any module of the package imports Rerun
    import rerun.blueprint  # noqa: F401
    from rerun.components import MarkerShape  # noqa: F401
except ImportError as exc:  # a broken or partial install: say what is missing, not a traceback
    raise OutputError("the Rerun dashboard needs rerun-sdk 0.41 "
                      "(pip install 'rerun-sdk==0.41.0')") from exc

from twin.views.dashboard.entities import DashboardError
from twin.views.dashboard.layout import (
    ACCEL_TITLES,
    CHANNEL_TITLES,
    CLEARANCE_TITLES,
    EVENT_RGB,
    IMPACT_RGB,
    LASH_RGB,
    MEASURED_RGB,
    RECORDED_TIMELINE,
    RELEASE_TIMELINE,
    RESIDUAL_RGB,
    SIGNAL_RGB,
    SIMULATED_RGB,
    blueprint,
)
from twin.views.dashboard.live import LiveDashboard
from twin.views.dashboard.rrd import write_rrd
from twin.views.dashboard.summary import summary_markdown

__all__ = [
    "ACCEL_TITLES",
    "CHANNEL_TITLES",
    "CLEARANCE_TITLES",
    "EVENT_RGB",
    "IMPACT_RGB",
    "LASH_RGB",
    "MEASURED_RGB",
    "RECORDED_TIMELINE",
    "RELEASE_TIMELINE",
    "RESIDUAL_RGB",
    "SIGNAL_RGB",
    "SIMULATED_RGB",
    "DashboardError",
    "LiveDashboard",
    "blueprint",
    "summary_markdown",
    "write_rrd",
]
