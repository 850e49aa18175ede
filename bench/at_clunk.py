"""Wall time and real-time factor of the at-clunk driving event (8 s simulated), per variant.

For each variant of ``twin.experiments.clunk.VARIANTS``: the wall time of the whole run (rigid-body
prediction, all windowed relaxation passes of the exact solver with inputs held per 0.2 ms, input
evaluation), best of ``--repeat`` runs after one warm-up (numba kernel load), the real-time factor
(simulated / wall), the number of exact runs and the impacts found.

Then the naive stiff approach for comparison: scipy Radau with the inputs evaluated continuously,
max step 0.1 ms (the paper's ode15s-style setting), rtol 1e-6, every lash crossing a located
event, over the 0.1 s across the brake release (4.45-4.55 s, the hardest stretch), scaled to 8 s.
That scaling flatters Radau: away from the impacts it would take the same 0.1 ms steps, so the
8 s figure is a lower bound of its cost. Runs on one core (BLAS threads pinned before numpy).

Usage: ``python bench/at_clunk.py [--repeat N] [--variants baseline,...] [--no-radau]``
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

from twin.experiments import clunk  # noqa: E402

RADAU_T0_S, RADAU_SPAN_S = 4.45, 0.1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--variants", default=",".join(clunk.VARIANTS))
    ap.add_argument("--no-radau", action="store_true")
    args = ap.parse_args()
    clunk.run("baseline", duration_s=0.2)  # warm-up: numba kernel load, imports
    print(f"{'variant':16s} {'wall s':>7s} {'RTF':>6s} {'exact runs':>10s} {'impacts':>8s}")
    base = None
    for name in args.variants.split(","):
        st = clunk.setup(name)
        best = None
        for _ in range(max(1, args.repeat)):
            r = clunk.run(st)
            if best is None or r.wall_s < best.wall_s:
                best = r
        assert best is not None
        if name == "baseline":
            base = best
        dur = float(best.sim.t_s[-1])
        print(f"{name:16s} {best.wall_s:7.2f} {dur / best.wall_s:6.1f} {best.passes:10d} "
              f"{len(best.sim.impacts):8d}")
    if args.no_radau:
        return 0
    if base is None:
        base = clunk.run("baseline")
    i = round(RADAU_T0_S / base.step_s)
    w0 = time.perf_counter()
    ref = clunk.reference_run(base.setup, RADAU_T0_S, base.sim.theta_rad[:, i],
                              base.sim.omega_rad_per_s[:, i], RADAU_SPAN_S, rtol=1e-6)
    wall = time.perf_counter() - w0
    scaled = wall * 8.0 / RADAU_SPAN_S
    print(f"radau continuous inputs, max step 0.1 ms: {wall:.2f} s for {RADAU_SPAN_S} s "
          f"({len(ref.impacts)} impacts) -> >= {scaled:.0f} s for 8 s "
          f"(RTF <= {8.0 / scaled:.3f}); exact with held inputs is "
          f"{scaled / base.wall_s:.0f}x faster")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
