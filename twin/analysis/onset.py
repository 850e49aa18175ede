"""The rocking onset rule shared by the replay and the live twin: where a record leaves its rest.

numpy only, so the live twin (:mod:`twin.live.rocking`) can import it at start-up without the
replay's heavier modules.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def motion_onset(x: FloatArray, early: NDArray[np.bool_]) -> int | None:
    """Index of the first sample of ``x`` (n,) that leaves the level of the ``early`` (n,)
    samples (their median) by 5 % of its largest excursion; None when nothing moves. The
    rocking onset rule of both the live twin and the replay."""
    dev = np.abs(x - float(np.median(x[early])))
    moving = np.flatnonzero(dev > 0.05 * float(dev.max()))
    return int(moving[0]) if moving.size else None
