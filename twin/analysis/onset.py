"""The rocking onset rule shared by the replay and the live twin: where a record leaves its rest.

numpy only, so the live twin (:mod:`twin.live.rocking`) can import it at start-up without the
replay's heavier modules.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: a hand pushes smoothly (a sine), so the twist creeps away from the rest: a low fraction
#: puts the onset near the true hands-on (5 % put it ~60 ms late on a 1.2 Hz rocking)
ONSET_FRACTION = 0.01


def motion_onset(x: FloatArray, early: NDArray[np.bool_]) -> int | None:
    """Index of the first sample of ``x`` (n,) that leaves the level of the ``early`` (n,)
    samples (their median) by :data:`ONSET_FRACTION` of its largest excursion; None when
    nothing moves. The rocking onset rule of both the live twin and the replay."""
    dev = np.abs(x - float(np.median(x[early])))
    moving = np.flatnonzero(dev > ONSET_FRACTION * float(dev.max()))
    return int(moving[0]) if moving.size else None
