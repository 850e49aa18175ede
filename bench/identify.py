"""``rigtwin identify`` on emulated tests with known truth: issue 12's targets, printed.

Makes (or reuses, ``--dir``) an experiment I and an experiment II recording of emulator rig
``--seed`` with their hidden truth (``rigtwin emulate --record --truth-json``, real time, about
6 s each), then:

A. experiment I, friction + damping + stiffness + hub inertia, gauge gains known (a rig file
   with the truth's gains as a shunt calibration), the twin's flywheel set split in two by a soft
   shaft (``stiffness.flywheel_shaft_nm_per_rad``: one roller per side, as the plant): friction,
   axle stiffness against the truth, NRMSE 0-4 s, per-cycle damping, solves and time; hold-out
   prediction of experiment II. A0: the same with the shipped rigid flywheel set; A1: A0 with
   separate left/right hub inertias (group ``inertia``); A2: A with them;
B. A without the friction element (viscous only): NRMSE, to set against A;
C. experiment II from A's file, lashes (+ friction, damping) free (the staged fit), and the
   plant's own sensitivity to its lashes (re-run with each 30 % larger);
D. experiment I with the gauge gains free (load-step start) with stiffness and hub inertia,
   without and with the bar accelerometers in the cost: gains against the truth.
E. (``--rocking``: A, then E only; several minutes) a rocking test of the same rig (hands-on
   phase recorded), the lashes alone free from A's file: each candidate lash pair is a new twin
   set-up (hand fit, free-state fit at the hands-off), over ``--rocking-window`` after the
   hands-off; lashes against the truth, solves and time.

Comparing with the truth (the plant's structure differs: 11 DOF, spline lash, stiffening tyre,
friction at each roller): friction as the hub-side torque of the twin's flywheel friction per
side (``F_fly * r_tyre / r_fly``; halved for the rigid set, which shares one torque between the
sides) against the roller friction; axle stiffness against the gauged axle and against axle and
spline in series; pawl lash in m at the pawl radius; final-drive lash against the truth's
``lash_at_ring_deg`` (mesh + mean spline lash seen at the ring). One core.

Usage: ``python bench/identify.py [--seed 1] [--dir /tmp/rigtwin-identify-bench] [--rocking]``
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
from twin.identify.fit import IdentifyResult, cost, identified_header, identify  # noqa: E402
from twin.identify.params import write_params  # noqa: E402
from twin.identify.rocking import rocking_twin  # noqa: E402
from twin.identify.simulate import Simulations, fit_data  # noqa: E402
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml  # noqa: E402


def recording(d: Path, experiment: str, seed: int) -> tuple[Path, dict[str, Any]]:
    rec, truth = d / f"{experiment}-{seed}.mcap", d / f"{experiment}-{seed}.truth.json"
    if not rec.exists():  # rocking: the emulator's default hold and pre-trigger (the rocking)
        pre = [] if experiment == "rocking" else ["--pre", "1"]
        rc = emulate_cmd.main(["-i", "virtual", "-c", f"idb{os.getpid()}", "--experiment",
                               experiment, "--seed", str(seed), *pre, "--post", "4.5",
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


def independent_rollers(path: Path) -> Path:
    """The shipped parameters with the flywheel set split by a soft shaft (0.06 Hz)."""
    path.write_text(DEFAULT_RIG_PARAMS.read_text().replace(
        "[damping]", "flywheel_shaft_nm_per_rad = 10.0\n\n[damping]", 1))
    return path


def plant_lash_sensitivity(experiment: str, seed: int) -> str:
    """The plant's own twist change (max over time / peak-to-peak) with each lash 30 % larger,
    and its impacts by flank."""
    import dataclasses  # lazy: bench-only
    from collections import Counter  # lazy: bench-only

    import numpy as np  # lazy: bench-only

    from emulator.plant import EmulatedTest, Plant  # lazy: bench-only

    test = EmulatedTest(experiment, 20.0, 20.0)
    base = Plant.hidden(seed)
    t = np.linspace(0.0, 4.0, 2001)

    def twists(plant: Plant) -> Any:
        st, traj = plant.trajectory(test, 4.0)
        z, _ = st.sample(traj, t)
        dl, n = plant.driveline, len(plant.driveline.dof_names)
        gs = [dl.g(dl.element(e).terms) for e in ("output_shaft", "axle_left", "axle_right")]
        return np.array([[g @ zz[:n] for g in gs] for zz in z])

    _, traj = base.trajectory(test, 4.0)
    sides = Counter(("far" if i.side < 0 else "loaded") for i in traj.impacts)
    w0 = twists(base)
    out = [f"plant impacts by flank: {dict(sides)}"]
    for name in ("pawl_lash_m", "mesh_lash_deg", "spline_lash_deg"):
        p = dataclasses.replace(base.physics, **{name: getattr(base.physics, name) * 1.3})
        w = twists(Plant(p, base.params, seed))
        out.append(f"{name} x1.3 changes the plant's twist by "
                   f"{float((np.abs(w - w0).max(0) / np.ptp(w0, 0)).max()):.1e} of peak-to-peak")
    return "; ".join(out)


def rocking_lashes(args: argparse.Namespace, rig: Any, a_file: Path, p1: dict[str, Any],
                   ph1: dict[str, Any]) -> None:
    """E: the lashes from a rocking test of the same rig, the rest fixed at A's values."""
    rr, tr = recording(args.dir, "rocking", args.seed)
    assert tr["plant"]["physics"] == ph1, "the rocking test's plant is not A's"
    mr = load_measured(rr, rig=rig)
    e = identify([mr], a_file, ["lash"], window_s=(0.0, args.rocking_window),
                 gauges=dict(rig.gauges))
    print(f"\nE. {rr.name}, lashes alone from A's file, {args.rocking_window:g} s after the "
          f"hands-off: {timing(e)} (each a new twin set-up: hand fit and free-state fit)")
    pawl_true = math.radians(p1["lash_deg"]["parking_pawl"]) * ph1["pawl_radius_m"]
    for name, truth, what in (("clearance.parking_pawl_lash_m", pawl_true, "m at the pawl"),
                              ("clearance.final_drive_lash_deg", p1["lash_at_ring_deg"],
                               "deg at the ring")):
        v = next((x for x in e.values if x.name == name), None)
        if v is None:
            print(f"  {name} ({what}): refused; truth {truth:.5g}  [<= 5 %]")
        else:
            print(f"  {name} ({what}) {rel(v.value, truth)} +- {v.se:.2g}, start "
                  f"{v.start:.5g}  [<= 5 %]")
    print(f"  NRMSE 0-{args.rocking_window:g} s: "
          f"{nrmse_line(e, (0.0, min(1.0, args.rocking_window)), False)}; cost "
          f"{e.cost_before:.4g} -> {e.cost_after:.4g}")
    if len(e.values) == 2:
        print(f"  corr(pawl, final drive) = {e.correlation[0, 1]:+.3f}")
    for w in e.warnings:
        print(f"  warning: {w}")
    # the lashes in series, seen at the hub (pawl: m at its radius -> rad, over the final drive)
    ratio = ph1["final_drive_ratio"]
    fitted = {v.name: v.value for v in e.values}

    def at_hub_deg(pawl_m: float, fd_deg: float) -> float:
        return math.degrees(pawl_m / ph1["pawl_radius_m"]) / ratio + fd_deg

    truth_v = {"clearance.parking_pawl_lash_m": pawl_true,
               "clearance.final_drive_lash_deg": p1["lash_at_ring_deg"]}
    got = {**read_toml(a_file)["clearance"],
           **{k.split(".", 1)[1]: v for k, v in fitted.items()}}
    hub = at_hub_deg(got["parking_pawl_lash_m"], got["final_drive_lash_deg"])
    print(f"  total lash at the hub {rel(hub, at_hub_deg(pawl_true, p1['lash_at_ring_deg']))} "
          "deg")
    # the cost at the true lashes (the rest at A's values): is the fit's optimum the truth's?
    win = (0.0, args.rocking_window)
    ts = rocking_twin(mr, a_file, dict(rig.gauges))
    fd = fit_data(mr, win, 0.005, ts.sensor_map)
    with Simulations(read_toml(a_file), [fd], win, dict(rig.gauges)) as sims:
        for tag, v in (("fitted", fitted), ("true", truth_v)):
            print(f"  cost at the {tag} lashes {cost([fd], sims.run(v), v):.4g}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=Path("/tmp/rigtwin-identify-bench"))
    ap.add_argument("--rocking", action="store_true", help="A, then E (lashes from rocking)")
    ap.add_argument("--rocking-window", type=float, default=1.0, metavar="S")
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

    split = independent_rollers(args.dir / "independent-rollers.toml")
    phys_k = {side: ph1[f"axle_{side}_nm_per_rad"] for side in ("left", "right")}

    def axles(res: IdentifyResult) -> None:
        for side, k_true in phys_k.items():
            k = res.value(f"stiffness.axle_{side}_nm_per_rad").value
            k_series = 1 / (1 / k_true + 1 / spline)
            print(f"  axle {side} stiffness {rel(k, k_true)} gauged axle; "
                  f"{100 * (k / k_series - 1):+.1f} % against axle + spline in series  [<= 3 %]")
        k_os = res.value("stiffness.output_shaft_nm_per_rad").value
        print(f"  output shaft stiffness {rel(k_os, ph1['output_shaft_nm_per_rad'])}")

    def friction_per_side(res: IdentifyResult, shared: bool) -> None:
        f_side = res.value("friction.torque_nm").value * r_tyre / r_fly / (2 if shared else 1)
        print(f"  friction per side (hub side) {rel(f_side, p1['roller_friction_nm'])}  [<= 10 %]")

    print(f"emulated rig seed {args.seed}: {r1.name}, {r2.name}")
    a = identify([m1], split, ["friction", "damping", "stiffness", "inertia.hub_kgm2"],
                 hold_out=[m2], gauges=known)
    print("\nA. experiment I, friction+damping+stiffness+hub inertia, gauge gains known, one "
          "flywheel half per side: " + timing(a) + "  [<= 10 s]")
    friction_per_side(a, shared=False)
    axles(a)
    for w in a.warnings:
        print(f"  warning: {w}")
    print(f"  NRMSE 0-4 s: {nrmse_line(a, (0.0, 4.0), False)}  [<= 0.03]")
    print(f"  NRMSE 0-1 s: {nrmse_line(a, (0.0, 1.0), False)}")
    print(f"  NRMSE 1-4 s: {nrmse_line(a, (1.0, 4.0), False)}")
    print(f"  hold-out {r2.name} NRMSE 0-2 s: {nrmse_line(a, (0.0, 2.0), True)}  [<= 0.05]")
    for cyc in a.cycles:
        print(f"  {Path(cyc.recording).name}: damping per cycle measured "
              f"{[round(z, 3) for z in cyc.measured_damping]}, twin "
              f"{[round(z, 3) for z in cyc.simulated_damping]} [within 0.03]; first mode "
              f"{cyc.measured_hz:.3f} / {cyc.simulated_hz:.3f} Hz")
    a_file = args.dir / "A.toml"
    write_params(a_file, a.document, identified_header(a, str(split)))
    if args.rocking:
        rocking_lashes(args, rig, a_file, p1, ph1)
        return

    for tag, start, free, what in (
            ("A0", DEFAULT_RIG_PARAMS, ["friction", "damping", "stiffness", "inertia.hub_kgm2"],
             "shipped rigid flywheel set, one hub inertia"),
            ("A1", DEFAULT_RIG_PARAMS, ["friction", "damping", "stiffness", "inertia"],
             "rigid set, left and right hub inertias free"),
            ("A2", split, ["friction", "damping", "stiffness", "inertia"],
             "split set, left and right hub inertias free")):
        a0 = identify([m1], start, free, hold_out=[m2], gauges=known)
        print(f"\n{tag}. as A, {what}: " + timing(a0) + f"; cost {a0.cost_after:.4g} "
              f"against {a.cost_after:.4g} in A")
        friction_per_side(a0, shared=True)
        axles(a0)
        for v in a0.values:
            if v.group == "inertia":
                print(f"  {v.name} = {v.value:.4g} (the plant's hubs are equal)")
        print(f"  NRMSE 0-4 s: {nrmse_line(a0, (0.0, 4.0), False)}; hold-out 0-2 s: "
              f"{nrmse_line(a0, (0.0, 2.0), True)}")

    b = identify([m1], split, ["damping", "stiffness", "inertia.hub_kgm2"], gauges=known)
    print("\nB. A without friction (viscous only): " + timing(b))
    print(f"  NRMSE 0-4 s: {nrmse_line(b, (0.0, 4.0), False)}")
    print(f"  NRMSE 1-4 s: {nrmse_line(b, (1.0, 4.0), False)}")
    print(f"  cost {b.cost_after:.4g} against {a.cost_after:.4g} with friction")

    c = identify([m2], a_file, ["lash", "friction", "damping"], gauges=known)
    print("\nC. experiment II from A's file, lashes + friction + damping (staged): " + timing(c))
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
    print("  " + plant_lash_sensitivity("mass-release-2", args.seed))

    for weight in (0.0, 1.0):
        d = identify([load_measured(r1)], split, ["friction", "damping", "stiffness",
                                                  "inertia.hub_kgm2", "gains"],
                     accel_weight=weight)
        print(f"\nD. experiment I, gauge gains free with stiffness and hub inertia (load-step "
              f"start), bar accelerometers weight {weight:g}: " + timing(d))
        for g in t1["gauges"]:
            gv = d.value(f"gain.{g['channel']}").value
            print(f"  gain {g['channel']} {rel(gv, g['gain_mv_per_rad'])}  [<= 2 %]")
        for g in t1["gauges"]:  # what the load step fixes: gain / stiffness
            ch = g["channel"]
            k = d.value(f"stiffness.{ch}_nm_per_rad").value
            ratio = (d.value(f"gain.{ch}").value / g["gain_mv_per_rad"]
                     * ph1[f"{ch}_nm_per_rad"] / k)
            print(f"  {ch}: stiffness {rel(k, ph1[f'{ch}_nm_per_rad'])}; gain/true x "
                  f"k_plant/k_twin = {ratio:.4f}")
        names = [v.name for v in d.values]
        for i, n in enumerate(names):
            for j in range(i + 1, len(names)):
                if abs(d.correlation[i, j]) > 0.9:
                    print(f"  corr({n}, {names[j]}) = {d.correlation[i, j]:+.3f}")


if __name__ == "__main__":
    main()
