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
D2. as D from A3's structure with the hub, torsion-bar and flywheel inertias known (a rig's
   CAD values, ``held``) instead of a free hub inertia: the gains then carry no inertia-scale
   error. D3: D2 with the output shaft's stiffness known too: its gain, which experiment I
   fixes only over that stiffness.
A3. A with the axle splines as clearances of their own (``[[extra_clearance]]`` with a
   stiffness and an inertia: the gauge sees the axle alone) and a stiffening tyre, at typical
   values, not the plant's: axles against the gauged axle, hold-out prediction of experiment II.
E. (``--rocking``: A, A3, then E, E3 and S; a few minutes) a rocking test of the same rig
   (hands-on phase recorded), the lashes free from A's file (E) and A3's (E3, four lashes),
   fitted together with the twin's state at the hands-off (its lowest modes' amplitudes, from
   one set-up), over ``--rocking-window`` after the hands-off; lashes against the truth.
E4. (``--descent``: A, A3, then E4 only; about 40 min) the four lashes by coordinate descent
   with a fresh set-up of the state (1 s free-state window) per point, from A3's file and from
   the plant's own values with the lashes at their defaults.
S. (``--structure`` alone, or after E) the twin of the plant's own values started from the
   plant's own state at the hands-off: can the twin's structure reproduce the rig's rocking,
   and how sharply does that pin each lash (NRMSE with each lash x0.8 / x1.25)?

Comparing with the truth (the plant's structure differs: 11 DOF, spline lash, stiffening tyre,
friction at each roller): friction as the hub-side torque of the twin's flywheel friction per
side (``F_fly * r_tyre / r_fly``; halved for the rigid set, which shares one torque between the
sides) against the roller friction; axle stiffness against the gauged axle and against axle and
spline in series; pawl lash in m at the pawl radius; final-drive lash against the truth's
``lash_at_ring_deg`` (mesh + mean spline lash seen at the ring). One core.

Usage: ``python bench/identify.py [--seed 1] [--dir /tmp/rigtwin-identify-bench] [--rocking |
--descent | --structure]``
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
from twin.identify.combined import pawl_at_ring_deg  # noqa: E402
from twin.identify.fit import IdentifyResult, cost, identified_header, identify  # noqa: E402
from twin.identify.params import write_params  # noqa: E402
from twin.identify.rocking import rocking_twin  # noqa: E402
from twin.identify.simulate import Simulations, fit_data  # noqa: E402
from twin.model.paramfile import DEFAULT_RIG_PARAMS, read_toml  # noqa: E402
from twin.model.structure import with_structure  # noqa: E402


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


def gains_case(tag: str, title: str, rec: Path, start: Path, free: list[str], weight: float,
               truth: dict[str, Any], held: dict[str, float] | None = None) -> IdentifyResult:
    """D, D2, D3: experiment I with the gains free; each gain (and its section's stiffness,
    where fitted) against the truth, and the correlation warnings."""
    d = identify([load_measured(rec)], start, free, accel_weight=weight, held=held)
    print(f"\n{tag}. {title}, bar accelerometers weight {weight:g}: " + timing(d))
    phys = truth["plant"]["physics"]
    for g in truth["gauges"]:
        ch = g["channel"]
        k = next((v.value for v in d.values if v.name == f"stiffness.{ch}_nm_per_rad"), None)
        print(f"  gain {ch} {rel(d.value(f'gain.{ch}').value, g['gain_mv_per_rad'])}  "
              "[<= 2 %]; stiffness " + (rel(k, phys[f"{ch}_nm_per_rad"]) if k is not None
                                         else "held"))
    for w in d.warnings:
        if "correlation" in w:
            print(f"  warning: {w}")
    return d


def independent_rollers(path: Path) -> Path:
    """The shipped parameters with the flywheel set split by a soft shaft (0.06 Hz)."""
    return write_params(path, with_structure(read_toml(DEFAULT_RIG_PARAMS), ["split-rollers"]))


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
                   ph1: dict[str, Any], tag: str = "E") -> None:
    """E: the lashes from a rocking test of the same rig, the rest fixed at ``a_file``'s values
    (A's, or A3's with the splines as clearances of their own: then the final drive against the
    mesh lash and each spline against its own)."""
    rr, tr = recording(args.dir, "rocking", args.seed)
    assert tr["plant"]["physics"] == ph1, "the rocking test's plant is not A's"
    mr = load_measured(rr, rig=rig)
    win = (0.0, args.rocking_window)
    e = identify([mr], a_file, ["lash"], window_s=win, gauges=dict(rig.gauges))
    n_state = sum(1 for v in e.values if v.group == "state")
    print(f"\n{tag}. {rr.name}, lashes from {a_file.name}, {args.rocking_window:g} s after the "
          f"hands-off, with the state there ({n_state} modal values): {timing(e)}")
    pawl_true = math.radians(p1["lash_deg"]["parking_pawl"]) * ph1["pawl_radius_m"]
    splines = "extra_clearance" in read_toml(a_file)
    truth_v = {"clearance.parking_pawl_lash_m": pawl_true,
               "clearance.final_drive_lash_deg": (ph1["mesh_lash_deg"] if splines
                                                  else p1["lash_at_ring_deg"])}
    if splines:
        truth_v.update({f"extra_clearance.spline_{side}.lash_deg": ph1["spline_lash_deg"]
                        for side in ("left", "right")})
    fitted = {v.name: v.value for v in e.values if v.group == "lash"}
    for name, truth in truth_v.items():
        fv = next((x for x in e.values if x.name == name), None)
        if fv is None:
            print(f"  {name}: refused; truth {truth:.5g}  [<= 5 %]")
        else:
            print(f"  {name} {rel(fv.value, truth)} +- {fv.se:.2g}, start {fv.start:.5g}  "
                  "[<= 5 %]")
    doc_a = read_toml(a_file)
    for v in e.combined:  # pawl + final drive at the ring, what the rocking fixes best
        sum_true = (pawl_at_ring_deg(doc_a, truth_v["clearance.parking_pawl_lash_m"])
                    + truth_v["clearance.final_drive_lash_deg"])
        print(f"  {v.name} {rel(v.value, sum_true)} +- {v.se:.2g}, start {v.start:.5g}  "
              "[the sum the split comes from]")
    print(f"  NRMSE 0-{args.rocking_window:g} s: "
          f"{nrmse_line(e, (0.0, min(1.0, args.rocking_window)), False)}; cost "
          f"{e.cost_before:.4g} -> {e.cost_after:.4g}")
    names = [v.name for v in e.values]
    for i, j in ((0, 1),) if len(fitted) >= 2 else ():
        print(f"  corr({names[i]}, {names[j]}) = {e.correlation[i, j]:+.3f}")
    for w in e.warnings:
        print(f"  warning: {w}")
    # the cost at the true lashes (the rest at the file's values, the state set up afresh):
    # is the fit's optimum the truth's?
    ts = rocking_twin(mr, a_file, dict(rig.gauges))
    fd = fit_data(mr, win, 0.005, ts.sensor_map)
    with Simulations(read_toml(a_file), [fd], win, dict(rig.gauges)) as sims:
        for what, vals in (("fitted", fitted), ("true", truth_v)):
            print(f"  cost at the {what} lashes (state set up afresh) "
                  f"{cost([fd], sims.run(vals), vals):.4g}")


def with_splines(src: Path, path: Path) -> Path:
    """``src`` with the axle splines as clearances of their own and a stiffening tyre, at a
    user's typical values (:mod:`twin.model.structure`), not the plant's."""
    return write_params(path, with_structure(read_toml(src), ["splines", "stiffening-tyre"]))


def rocking_descent(args: argparse.Namespace, rig: Any, start: Path | dict[str, Any],
                    ph1: dict[str, Any], tag: str) -> None:
    """E4: the lashes by coordinate descent, a fresh set-up of the state at the hands-off (the
    free-state fit over the whole 1 s window) at every point: slow (~30 s a point), but the
    state follows the lashes, which the anchored fit's does not."""
    from twin.identify.params import with_values  # lazy: bench-only
    from twin.identify.rocking import rocking_anchor  # lazy: bench-only

    rr, _ = recording(args.dir, "rocking", args.seed)
    mr = load_measured(rr, rig=rig)
    doc = read_toml(start) if isinstance(start, Path) else start
    names = ["clearance.parking_pawl_lash_m", "clearance.final_drive_lash_deg",
             "extra_clearance.spline_left.lash_deg", "extra_clearance.spline_right.lash_deg"]
    truth = [ph1["pawl_lash_m"], ph1["mesh_lash_deg"], ph1["spline_lash_deg"],
             ph1["spline_lash_deg"]]
    lash = {n: (float(doc["clearance"][n.split(".")[1]]) if n.startswith("clearance.") else
                float(next(c["lash_deg"] for c in doc["extra_clearance"]
                           if c["name"] == n.split(".")[1])))
            for n in names}
    path = args.dir / f"descent-{tag}.toml"
    win = (0.0, 1.0)
    runs = 0

    def cost_at(values: dict[str, float]) -> float:
        nonlocal runs
        runs += 1
        write_params(path, with_values(doc, values))
        ts = rocking_twin(mr, path, dict(rig.gauges), window_s=win[1])
        fd = fit_data(mr, win, 0.005, ts.sensor_map)
        with Simulations(read_toml(path), [fd], win, dict(rig.gauges),
                         anchors={0: rocking_anchor(mr, ts)}) as sims:
            return cost([fd], sims.run({}), {})

    def where() -> str:
        return ", ".join(f"{n.split('.')[1]} {100 * (lash[n] / t - 1):+.1f} %"
                         for n, t in zip(names, truth, strict=True))

    import time  # lazy: bench-only

    t0 = time.perf_counter()
    best = cost_at(lash)
    print(f"\nE4 ({tag}). {rr.name}, the four lashes by coordinate descent, a fresh 1 s "
          f"free-state set-up per point; start cost {best:.4g}: {where()}")
    for mults in ((0.8, 0.9, 1.1, 1.25), (0.94, 0.97, 1.03, 1.06)):
        for name in names:
            here = lash[name]
            for f in mults:
                c = cost_at({**lash, name: here * f})
                if c < best:
                    best, lash[name] = c, here * f
        print(f"  after the x{mults[0]:g}..x{mults[-1]:g} sweep: cost {best:.4g}; {where()}")
    at_hub = [math.degrees(lash[names[0]] / ph1["pawl_radius_m"]) / ph1["final_drive_ratio"]
              + lash[names[1]], math.degrees(truth[0] / ph1["pawl_radius_m"])
              / ph1["final_drive_ratio"] + truth[1]]
    print(f"  pawl + final drive at the hub {rel(at_hub[0], at_hub[1])} deg; cost at the true "
          f"lashes {cost_at(dict(zip(names, truth, strict=True))):.4g}; {runs} set-ups, "
          f"{time.perf_counter() - t0:.0f} s")


def truth_params(seed: int, contact_damping: bool = True, stiffening: bool = True,
                 splines: bool = True) -> dict[str, Any]:
    """The twin's parameter document mapped from emulator rig ``seed``'s hidden physics, as far
    as the twin's structure allows (the tyre keeps a small inertia and a stiff roller contact;
    the flywheel halves carry the rollers at the twin's tyre radius). ``splines``: the splines
    as clearances with their own part (else lumped: axle and spline in series, the spline lash
    added to the final drive's); ``stiffening``: the plant's tyre knee; ``contact_damping``:
    the plant's contact damping at the pawl and the final drive."""
    from emulator.plant import Plant  # lazy: bench-only

    ph = Plant.hidden(seed).physics
    d = read_toml(DEFAULT_RIG_PARAMS)
    rt, rf = d["geometry"]["tyre_radius_m"], d["geometry"]["flywheel_radius_m"]
    tyre_j = 0.6
    d["inertia"].update(
        trans_ring_gear_kgm2=ph.trans_ring_kgm2, output_shaft_kgm2=ph.os_flange_kgm2,
        propshaft_mid_kgm2=ph.prop_tube_kgm2, fd_pinion_kgm2=ph.pinion_kgm2,
        fd_ring_kgm2=ph.diff_kgm2 + (0.0 if splines else 2 * ph.axle_inner_kgm2),
        hub_kgm2=ph.hub_kgm2, torsion_bar_kgm2=ph.bar_kgm2, tyre_kgm2=tyre_j,
        flywheel_kgm2=2 * (ph.roller_kgm2 - tyre_j) * (rf / rt) ** 2)
    axle = {side: float(getattr(ph, f"axle_{side}_nm_per_rad")) for side in ("left", "right")}
    if not splines:
        axle = {k: 1 / (1 / v + 1 / ph.spline_nm_per_rad) for k, v in axle.items()}
    d["stiffness"].update(
        parking_pawl_n_per_m=ph.pawl_n_per_m, output_shaft_nm_per_rad=ph.output_shaft_nm_per_rad,
        propshaft_front_nm_per_rad=ph.prop_joint_nm_per_rad,
        propshaft_rear_nm_per_rad=ph.prop_rear_nm_per_rad,
        final_drive_mesh_n_per_m=ph.mesh_n_per_m, axle_left_nm_per_rad=axle["left"],
        axle_right_nm_per_rad=axle["right"], tyre_nm_per_rad=ph.tyre_nm_per_rad,
        tyre_roller_n_per_m=1e7, flywheel_shaft_nm_per_rad=10.0)
    d["damping"].update(
        output_shaft_nms_per_rad=ph.shaft_nms_per_rad, propshaft_nms_per_rad=ph.shaft_nms_per_rad,
        axle_nms_per_rad=ph.shaft_nms_per_rad, tyre_nms_per_rad=ph.tyre_nms_per_rad,
        tyre_inertial_each_nms_per_rad=ph.roller_nms_per_rad)
    if contact_damping:
        z, r_p = ph.contact_damping_ratio, ph.ring_radius_m / ph.final_drive_ratio
        d["damping"]["parking_pawl_contact_ns_per_m"] = (
            2 * z * math.sqrt(ph.pawl_n_per_m * ph.trans_ring_kgm2) / ph.pawl_radius_m)
        d["damping"]["final_drive_contact_ns_per_m"] = (
            2 * z * math.sqrt(ph.mesh_n_per_m * ph.pinion_kgm2) / r_p)
    d["geometry"]["parking_pawl_radius_m"] = ph.pawl_radius_m
    d["clearance"].update(parking_pawl_lash_m=ph.pawl_lash_m, final_drive_lash_deg=(
        ph.mesh_lash_deg + (0.0 if splines else ph.spline_lash_deg)))
    load = d["load"]  # the plant's mean load through the magnet mass
    load["electromagnet_mass_kg"] = (
        ph.mean_load_torque_nm / load["g_m_per_s2"]
        - load["torsion_bar_mass_kg"] * load["torsion_bar_cg_arm_m"]) / load["arm_length_m"]
    d["friction"] = [{"coordinate": c, "torque_nm": ph.roller_friction_nm * rf / rt,
                      "stiction_torque_nm": ph.roller_stiction_nm * rf / rt}
                     for c in ("flywheel", "flywheel_right")]
    if splines:
        d["extra_clearance"] = [
            {"name": f"spline_{s}", "shaft": f"axle_{s}", "lash_deg": ph.spline_lash_deg,
             "stiffness_nm_per_rad": ph.spline_nm_per_rad, "inertia_kgm2": ph.axle_inner_kgm2}
            for s in ("left", "right")]
    if stiffening:
        d["tyre_stiffening"] = {"breakpoint_rad": ph.tyre_knee_rad, "extra_stiffness_nm_per_rad":
                                ph.tyre_nm_per_rad * (ph.tyre_stiffening - 1)}
    return d


CHANNELS = ("axle_left", "axle_right", "output_shaft")  # the plant's twist outputs, in order
# the twin's coordinates on the plant's (the plant's angles are positive along the load)
PLANT_DOF = {"trans_ring_gear": "trans_ring", "output_shaft": "os_flange",
             "propshaft_mid": "prop_tube", "fd_pinion": "pinion", "fd_ring": "diff",
             "hub_left": "hub_left", "hub_right": "hub_right", "tyre_left": "roller_left",
             "tyre_right": "roller_right", "spline_left": "axle_in_left",
             "spline_right": "axle_in_right"}


def structure_check(seed: int, window_s: float = 1.0) -> None:
    """S: the twin of the plant's own values (:func:`truth_params`) started at the plant's own
    state at the hands-off of its rocking test: NRMSE of the free response against the plant's
    noise-free twist, at the true lashes and with each lash x0.8 / x1.25, and with parts of the
    structure left out. Says whether the twin can reproduce the rig at all, and how sharply
    its rocking pins the lashes, apart from any fitting."""
    import numpy as np  # lazy: bench-only

    from emulator.plant import Plant, get_experiment  # lazy: bench-only
    from twin.analysis.freestate import contact_state  # lazy: bench-only
    from twin.identify.params import with_values  # lazy: bench-only
    from twin.model.paramfile import params_from_mapping  # lazy: bench-only
    from twin.model.rig import build_rig  # lazy: bench-only
    from twin.solvers.exact.solver import ExactSolver  # lazy: bench-only

    plant = Plant.hidden(seed)
    t = np.linspace(0.0, window_s, 2001)
    out = plant.simulate(get_experiment("rocking"), np.r_[0.0, t])
    ref = [out.twist_axle_left_rad[1:], out.twist_axle_right_rad[1:],
           out.twist_output_shaft_rad[1:]]
    twins: list[list[Any]] = []  # each run's twist channels, for the sensitivity below

    def nrmse(doc: dict[str, Any], kick: float = 0.0) -> list[float]:
        """Against the plant; ``kick``: relative change of the start velocities."""
        p = params_from_mapping(doc, "truth")
        s = build_rig(p)
        th, om = np.zeros(s.n_dof), np.zeros(s.n_dof)
        for i, name in enumerate(s.dof_names):
            if name in PLANT_DOF:
                k = plant.driveline.dof(PLANT_DOF[name])
                th[i], om[i] = -out.theta_rad[k, 0], -out.omega_rad_per_s[k, 0]
        ratio = p.geometry_tyre_radius_m / p.geometry_flywheel_radius_m
        for fly, tyre in (("flywheel", "tyre_left"), ("flywheel_right", "tyre_right")):
            th[s.dof(fly)], om[s.dof(fly)] = th[s.dof(tyre)] * ratio, om[s.dof(tyre)] * ratio
        q = np.zeros(s.n_dof)
        assert s.load is not None
        q[list(s.load.dofs)] = s.load.torque_sign * s.load.mean_load_torque_nm
        om = om * (1.0 + kick)
        raw = ExactSolver(s).run(th, om, contact_state(s, th), np.zeros(1), q[None, :], t,
                                 float(t[-1]))
        twins.append([s.channel(f"twist_{ch}").evaluate(raw.theta_rad) for ch in CHANNELS])
        return [float(np.sqrt(np.mean((tw - r) ** 2)) / np.ptp(r))
                for tw, r in zip(twins[-1], ref, strict=True)]

    def fmt(v: list[float]) -> str:
        return "/".join(f"{x:.4f}" for x in v)

    full = truth_params(seed)
    print(f"\nS. the twin of the plant's values from the plant's state at the hands-off of its "
          f"rocking, NRMSE over {window_s:g} s (axle L/R, output shaft) against the plant:")
    print(f"  true lashes: {fmt(nrmse(full))}")
    lashes = {"clearance.parking_pawl_lash_m": full["clearance"]["parking_pawl_lash_m"],
              "clearance.final_drive_lash_deg": full["clearance"]["final_drive_lash_deg"],
              "extra_clearance.spline_left.lash_deg": full["extra_clearance"][0]["lash_deg"]}
    for name, v in lashes.items():
        print(f"  {name} x0.8: {fmt(nrmse(with_values(full, {name: 0.8 * v})))}, x1.25: "
              f"{fmt(nrmse(with_values(full, {name: 1.25 * v})))}")
    # the split: each pawl lash with the final-drive lash that fits best beside it
    pawl, fd = lashes["clearance.parking_pawl_lash_m"], lashes["clearance.final_drive_lash_deg"]
    for fp in (0.8, 0.9, 1.1, 1.2):
        best = min(((ff, nrmse(with_values(full, {"clearance.parking_pawl_lash_m": fp * pawl,
                                                   "clearance.final_drive_lash_deg": ff * fd})))
                    for ff in np.linspace(0.5, 1.6, 23)), key=lambda x: sum(x[1]))
        print(f"  pawl x{fp:g} with the best final drive (x{best[0]:.2f}): {fmt(best[1])}")
    # how fast a tiny change of the state grows: the clunks' re-contacts amplify it
    nrmse(full)
    nrmse(full, kick=1e-9)
    growth = [max(float(np.max(np.abs(b[t <= te] - a[t <= te]))) / float(np.ptp(a))
                  for a, b in zip(twins[-2], twins[-1], strict=True))
              for te in (0.1, 0.3, 0.6, 1.0)]
    print("  start velocities x(1 + 1e-9): largest change of a twist channel over its range "
          "within 0.1 / 0.3 / 0.6 / 1.0 s: " + " / ".join(f"{g:.1e}" for g in growth))
    for what, doc in (("without contact damping", truth_params(seed, contact_damping=False)),
                      ("without the tyre stiffening", truth_params(seed, stiffening=False)),
                      ("splines lumped (axle+spline in series, lash on the final drive)",
                       truth_params(seed, splines=False))):
        print(f"  {what}: {fmt(nrmse(doc))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=Path("/tmp/rigtwin-identify-bench"))
    ap.add_argument("--rocking", action="store_true", help="A, then E (lashes from rocking)")
    ap.add_argument("--rocking-window", type=float, default=1.0, metavar="S")
    ap.add_argument("--structure", action="store_true",
                    help="S only: the twin of the plant's values from the plant's own state")
    ap.add_argument("--descent", action="store_true",
                    help="E4 only (~40 min): the lashes by coordinate descent with a fresh "
                    "set-up per point, from A3's file and from the plant's own values")
    args = ap.parse_args()
    if args.structure:
        structure_check(args.seed, args.rocking_window)
        return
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

    spl = with_splines(split, args.dir / "splines.toml")
    a3 = identify([m1], spl, ["friction", "damping", "stiffness", "inertia.hub_kgm2"],
                  hold_out=[m2], gauges=known)
    print("\nA3. as A, the axle splines as clearances of their own (the gauge on the axle "
          "alone) and a stiffening tyre, both at typical values: " + timing(a3) +
          f"; cost {a3.cost_after:.4g} against {a.cost_after:.4g} in A")
    friction_per_side(a3, shared=False)
    for side, k_true in phys_k.items():
        k = a3.value(f"stiffness.axle_{side}_nm_per_rad").value
        print(f"  axle {side} stiffness {rel(k, k_true)} against the gauged axle  [<= 3 %]")
    print(f"  NRMSE 0-4 s: {nrmse_line(a3, (0.0, 4.0), False)}  [<= 0.03]")
    print(f"  hold-out {r2.name} NRMSE 0-2 s: {nrmse_line(a3, (0.0, 2.0), True)}  [<= 0.05]")
    a3_file = args.dir / "A3.toml"
    write_params(a3_file, a3.document, identified_header(a3, str(spl)))
    if args.descent:
        rocking_descent(args, rig, a3_file, ph1, "A3")
        known_rest = truth_params(args.seed)  # the rest of the rig known, lashes at defaults
        known_rest["clearance"].update(parking_pawl_lash_m=0.0038, final_drive_lash_deg=1.1)
        for c in known_rest["extra_clearance"]:
            c["lash_deg"] = 0.45
        rocking_descent(args, rig, known_rest, ph1, "plant values")
        return
    if args.rocking:
        rocking_lashes(args, rig, a_file, p1, ph1, "E")
        rocking_lashes(args, rig, a3_file, p1, ph1, "E3")
        structure_check(args.seed, args.rocking_window)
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
        d = gains_case("D", "experiment I, gauge gains free with stiffness and hub inertia "
                       "(load-step start)", r1, split, ["friction", "damping", "stiffness",
                                                        "inertia.hub_kgm2", "gains"],
                       weight, t1)
        for g in t1["gauges"]:  # what the load step fixes: gain / stiffness
            ch = g["channel"]
            k = d.value(f"stiffness.{ch}_nm_per_rad").value
            ratio = (d.value(f"gain.{ch}").value / g["gain_mv_per_rad"]
                     * ph1[f"{ch}_nm_per_rad"] / k)
            print(f"  {ch}: gain/true x k_plant/k_twin = {ratio:.4f}")

    # D2: what a rig's CAD gives (hub, torsion bar and flywheel inertias), the rest typical;
    # D3: and the output shaft's stiffness from its geometry (G J / L), held with --set
    tp = truth_params(args.seed)
    cad = {f"inertia.{key}": tp["inertia"][key]
           for key in ("hub_kgm2", "torsion_bar_kgm2", "flywheel_kgm2")}
    shaft = {"stiffness.output_shaft_nm_per_rad": tp["stiffness"]["output_shaft_nm_per_rad"]}
    for weight in (0.0, 1.0):
        gains_case("D2", "as D from A3's structure with the rig's hub, bar and flywheel "
                   "inertias known (--set; no hub inertia free)", r1, spl,
                   ["friction", "damping", "stiffness", "gains"], weight, t1, cad)
    gains_case("D3", "D2 with the output shaft's stiffness known too (--set)", r1, spl,
               ["friction", "damping", "stiffness.axle_left_nm_per_rad",
                "stiffness.axle_right_nm_per_rad", "stiffness.tyre_nm_per_rad", "gains"],
               0.0, t1, {**cad, **shaft})


if __name__ == "__main__":
    main()
