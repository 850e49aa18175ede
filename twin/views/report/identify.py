"""The identification report PNG: measured twist against the twin before and after, per test."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt

from twin.analysis.testrun import TWIST_CHANNELS
from twin.identify.fit import IdentifyResult
from twin.views.report.png import save_png


def write_identify_report(result: IdentifyResult, path: Path) -> Path:
    """One row per recording (held-out ones marked), one column per twist channel."""
    rows = max(len(result.traces), 1)
    fig, axes = plt.subplots(rows, len(TWIST_CHANNELS), figsize=(15, 3.2 * rows), squeeze=False)
    for r, tr in enumerate(result.traces):
        for c, ch in enumerate(TWIST_CHANNELS):
            ax = axes[r][c]
            ax.plot(tr.t_s, 1e3 * tr.measured_rad[ch], color="black", lw=1.0, label="measured")
            ax.plot(tr.t_s, 1e3 * tr.before_rad[ch], color="tab:grey", lw=0.8, ls="--",
                    label="twin, start parameters")
            ax.plot(tr.t_s, 1e3 * tr.after_rad[ch], color="tab:red", lw=0.9,
                    label="twin, identified")
            tag = " (held out)" if tr.held_out else ""
            ax.set_title(f"{Path(tr.recording).name}{tag}: {ch}", fontsize=9)
            ax.set_xlabel("time from release (s)")
            ax.set_ylabel("twist (mrad)")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    try:
        save_png(fig, path, dpi=90)
    finally:
        plt.close(fig)
    return path
