"""``rigtwin identify`` on emulated tests with known truth: issue 12's targets, printed.

Makes (or reuses, ``--dir``) an experiment I and an experiment II recording of emulator rig
``--seed`` with their hidden truth (``rigtwin emulate --record --truth-json``, real time, about
6 s each), then:

A. experiment I, friction + damping + stiffness + hub inertia, gauge gains known (a rig file
   with the truth's gains as a shunt calibration): friction, axle stiffness against the truth,
   NRMSE 0-4 s, per-cycle damping, solves and time; hold-out prediction of experiment II;
B. the same without the friction element (viscous only): NRMSE, to set against A;
C. experiment II from A's file, lashes (+ friction, damping) free: pawl and final-drive lash;
D. experiment I with the gauge gains free (shipped rig, load-step start) with the stiffnesses:
   gains against the truth, their correlation.

Comparing with the truth (the plant's structure differs: 11 DOF, spline lash, stiffening tyre,
friction at each roller): friction as the hub-side torque of the twin's flywheel friction per
side (``F_fly * r_tyre / r_fly / 2``) against the roller friction; axle stiffness as the series
stiffness of axle and spline; pawl lash in m at the pawl radius; final-drive lash against the
truth's ``lash_at_ring_deg`` (mesh + mean spline lash seen at the ring). One core.

Usage: ``python bench/identify.py [--seed 1] [--dir /tmp/rigtwin-identify-bench]``
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from daq.schema import DEFAULT_DBC  # noqa: E402
from rigtwin.commands import emulate as emulate_cmd  # noqa: E402
from twin.analysis.measured import load_measured  # noqa: E402
from twin.analysis.rigfile import SHIPPED_RIG_PATH, load_rig  # noqa: E402
from twin.identify.fit import IdentifyResult, identified_header, identify  # noqa: E402
from twin.identify.params import write_params  # noqa: E402
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml  # noqa: E402


def recording(d: Path, experiment: str, seed: int) -> tuple[Path, dict[str, Any]]:
    rec, truth = d / f"{experiment}-{seed}.mcap", d / f"{experiment}-{seed}.truth.json"
    if not rec.exists():
        rc = emulate_cmd.main(["-i", "virtual", "-c", f"idb{os.getpid()}", "--experiment",
                               experiment, "--seed", str(seed), "--pre", "1", "--post", "4.5",
                               "--record", str(rec), "--truth-json", str(truth), "-q",
                               "--force"])
        if rc != 0:
            raise SystemExit(f"emulate failed ({rc})")
    return rec, json.loads(truth.read_text())


def rel(a: float, b: float) -> str:
    return f"{a:.5g} vs truth {b:.5g} ({100 * (a / b - 1):+.1f} %)"


def nrmse_line(res: IdentifyResult, window: tuple[float, float], held: bool) -> str:
    rows = [c for c in res.nrmse if c.window_s == window and c.held_out == held]
    return "  ".join(f"{c.channel} {c.before:.3f}->{c.after:.3f}" for c in rows)


def timing(res: IdentifyResult) -> str:
    return (f"{res.n_solves} solves, {1e3 * res.solve_wall_s / max(res.n_solves, 1):.0f} ms "
            f"each, {res.wall_s:.1f} s in all")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=Path("/tmp/rigtwin-identify-bench"))
    args = ap.parse_args()
    args.dir.mkdir(parents=True, exist_ok=True)
    r1, t1 = recording(args.dir, "mass-release-1", args.seed)
    r2, _ = recording(args.dir, "mass-release-2", args.seed)
    p1, ph1 = t1["plant"], t1["plant"]["physics"]
    rig_path = args.dir / "known-gauges.toml"
    text = SHIPPED_RIG_PATH.read_text().replace('dbc = "shipped"', f'dbc = "{DEFAULT_DBC}"')
    rig_path.write_text(text + "".join(
        f'\n[gauges.{g["channel"]}]\ngain_mv_per_rad = {g["gain_mv_per_rad"]!r}\n'
        'source = "shunt"\n' for g in t1["gauges"]))
    rig = load_rig(rig_path)
    m1, m2 = load_measured(r1, rig=rig), load_measured(r2, rig=rig)
    known = dict(rig.gauges)
    doc = read_toml(DEFAULT_RIG_PARAMS)
    r_tyre, r_fly = doc["geometry"]["tyre_radius_m"], doc["geometry"]["flywheel_radius_m"]
    spline = ph1["spline_nm_per_rad"]

    print(f"emulated rig seed {args.seed}: {r1.name}, {r2.name}")
    a = identify([m1], DEFAULT_RIG_PARAMS, ["friction", "damping", "stiffness", "inertia"],
                 hold_out=[m2], gauges=known)
    print("\nA. experiment I, friction+damping+stiffness+hub inertia, gauge gains known: "
          + timing(a))
    f_side = a.value("friction.torque_nm").value * r_tyre / r_fly / 2
    print(f"  friction per side (hub side) {rel(f_side, p1['roller_friction_nm'])}  [<= 10 %]")
    for side in ("left", "right"):
        k = a.value(f"stiffness.axle_{side}_nm_per_rad").value
        k_true = 1 / (1 / ph1[f"axle_{side}_nm_per_rad"] + 1 / spline)
        print(f"  axle {side} stiffness (axle + spline in series) {rel(k, k_true)}  [<= 3 %]")
    for w in a.warnings:
        print(f"  warning: {w}")
    print(f"  NRMSE 0-4 s: {nrmse_line(a, (0.0, 4.0), False)}  [<= 0.03]")
    print(f"  NRMSE 0-1 s: {nrmse_line(a, (0.0, 1.0), False)}")
    print(f"  NRMSE 1-4 s: {nrmse_line(a, (1.0, 4.0), False)}")
    print(f"  hold-out {r2.name} NRMSE 0-2 s: {nrmse_line(a, (0.0, 2.0), True)}  [<= 0.05]")
    for c in a.cycles:
        print(f"  {Path(c.recording).name}: damping per cycle measured "
              f"{[round(z, 3) for z in c.measured_damping]}, twin "
              f"{[round(z, 3) for z in c.simulated_damping]} [within 0.03]; first mode "
              f"{c.measured_hz:.3f} / {c.simulated_hz:.3f} Hz")
    a_file = args.dir / "A.toml"
    write_params(a_file, a.document, identified_header(a, str(DEFAULT_RIG_PARAMS)))

    b = identify([m1], DEFAULT_RIG_PARAMS, ["damping", "stiffness", "inertia"], gauges=known)
    print("\nB. the same without friction (viscous only): " + timing(b))
    print(f"  NRMSE 0-4 s: {nrmse_line(b, (0.0, 4.0), False)}")
    print(f"  NRMSE 1-4 s: {nrmse_line(b, (1.0, 4.0), False)}")
    print(f"  cost {b.cost_after:.4g} against {a.cost_after:.4g} with friction")

    c = identify([m2], a_file, ["lash", "friction", "damping"], gauges=known)
    print("\nC. experiment II from A's file, lashes + friction + damping: " + timing(c))
    pawl_true = math.radians(p1["lash_deg"]["parking_pawl"]) * ph1["pawl_radius_m"]
    fitted = {v.name: v.value for v in c.values}
    for name, truth, what in (("clearance.parking_pawl_lash_m", pawl_true, "m at the pawl"),
                              ("clearance.final_drive_lash_deg", p1["lash_at_ring_deg"],
                               "deg at the ring")):
        if name in fitted:
            print(f"  {name} ({what}) {rel(fitted[name], truth)}  [<= 5 %]")
        else:
            print(f"  {name} ({what}): refused; truth {truth:.5g}  [<= 5 %]")
    print(f"  NRMSE 0-4 s: {nrmse_line(c, (0.0, 4.0), False)}")
    for w in c.warnings:
        print(f"  warning: {w}")

    d = identify([load_measured(r1)], DEFAULT_RIG_PARAMS,
                 ["friction", "damping", "stiffness", "gains"])
    print("\nD. experiment I, gauge gains free with the stiffnesses (load-step start): "
          + timing(d))
    for g in t1["gauges"]:
        v = d.value(f"gain.{g['channel']}").value
        print(f"  gain {g['channel']} {rel(v, g['gain_mv_per_rad'])}  [<= 2 %]")
    names = [v.name for v in d.values]
    for i, n in enumerate(names):
        for j in range(i + 1, len(names)):
            if abs(d.correlation[i, j]) > 0.5:
                print(f"  corr({n}, {names[j]}) = {d.correlation[i, j]:+.3f}")


if __name__ == "__main__":
    main()
