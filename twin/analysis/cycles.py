"""Per-cycle frequency and damping of a simulated response (the paper's figure 19 for the twin).

The measured side gets these from :func:`twin.analysis.metrics.per_cycle` (inside ``compare``);
here the same function runs on a :class:`~twin.solvers.integrate.SimulationResult`'s channel, with
the lash passages taken from the solver's contact timeline (exact, not guessed from flat
strain), so the model's cycle-by-cycle damping can be overlaid on the measured one. With dry
friction the damping ratio per cycle rises as the amplitude falls (a linear decay of the ranges);
a viscous model gives the same ratio in every cycle. Pure numerics, no I/O.
"""

from __future__ import annotations

from twin.analysis.comparison import CycleFit
from twin.analysis.metrics import CompareOptions, lash_from_timeline, per_cycle
from twin.model.system import System
from twin.solvers.integrate import SimulationResult


def simulated_cycles(result: SimulationResult, channel: str, *, system: System | None = None,
                     t_release_s: float = 0.0, lowpass_hz: float | None = None,
                     opts: CompareOptions | None = None) -> CycleFit:
    """Half-cycle frequencies and per-cycle damping ratios of ``result.channels[channel]``.

    Parameters
    ----------
    result : a simulation; ``channel`` one of its channels (e.g. ``twist_axle_left``)
    system : the simulated model; when given, its stiffness kinks (``counts_impacts`` False,
        e.g. a stiffening tyre) are not taken for lash passages
    t_release_s : the release instant; cycles are counted from there
    lowpass_hz : zero-phase low-pass cut-off applied first (None: the raw channel)
    opts : the comparison's options (floor fraction, lash merging); None: the defaults
    """
    opts = CompareOptions() if opts is None else opts
    t = result.t_s - t_release_s
    kinks = system.stiffness_kinks if system else frozenset()
    keep = [k for k, name in enumerate(result.clearance_names) if name not in kinks]
    lash = lash_from_timeline(result.state_t_s - t_release_s, result.states[:, keep],
                              [result.clearance_names[k] for k in keep], float(t[-1]), opts)
    intervals = [(float(a), float(b)) for ivs in lash["intervals_s"].values() for a, b in ivs]
    fit = per_cycle(t, result.channels[channel], lowpass_hz=lowpass_hz, t_min=0.0,
                    floor_fraction=opts.floor_fraction, lash_intervals=intervals)
    return CycleFit.from_dict(fit)
