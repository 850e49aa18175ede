"""The emulator's own plant: integration cost and the rig figures per experiment and seed.

Prints, per test: CPU time to integrate 5 s after the drop, knots (steps + kinks), regimes
visited, regime changes, impacts, when the rollers stuck for good, and the first mode. The
tests check the numerics against closed forms; the speed lives here.

    python bench/emulator_plant.py                 # nominal rig, the three tests
    python bench/emulator_plant.py --seeds 0 1 2 3
"""

from __future__ import annotations

import argparse
import time

from emulator.plant import Plant, get_experiment
from emulator.truth import plant_truth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--post", type=float, default=5.0)
    args = ap.parse_args()
    print(f"{'seed':>4} {'test':<15} {'cpu s':>6} {'knots':>7} {'regimes':>7} {'changes':>7} "
          f"{'impacts':>7} {'still at s':>10} {'f1 Hz':>6}")
    for seed in args.seeds:
        for name in ("mass-release-1", "mass-release-2", "rocking"):
            plant = Plant.hidden(seed)
            test = get_experiment(name)
            t0 = time.process_time()
            stepper, traj = plant.trajectory(test, args.post)
            cpu = time.process_time() - t0
            truth = plant_truth(plant, test, args.post)
            still = "-" if truth.motion_stop_t_s is None else f"{truth.motion_stop_t_s:.3f}"
            print(f"{seed:>4} {name:<15} {cpu:>6.2f} {len(traj.t_s):>7} "
                  f"{len(stepper.matrices):>7} {len(traj.events):>7} {len(traj.impacts):>7} "
                  f"{still:>10} {truth.modes_hz[0]:>6.3f}")


if __name__ == "__main__":
    main()
