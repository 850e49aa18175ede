"""``rigtwin demo``: the main job on a machine with no rig and no CAN kernel.

The rig emulator puts a mass-release test on python-can's virtual bus, the recorder captures it
with the release trigger armed, and the twin is run against the recording: the simulated
experiment uses the masses and load arm the rig reported in its status message, and the
measured first-mode frequency and twist step are set against the model's.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from daq.errors import DaqError
from twin.errors import TwinError

DEFAULT_OUT_DIR = Path("recordings")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin demo",
        description=(
            "Run an emulated mass-release test over a virtual CAN bus with the trigger armed, "
            "record it to recordings/demo-<time>.mcap, then run the twin against the recording "
            "and write a JSON summary and the simulated channels (.npz) beside it."
        ),
    )
    p.add_argument("--experiment", default="mass-release-2",
                   choices=("mass-release-1", "mass-release-2"),
                   help="emulated experiment (default: %(default)s)")
    p.add_argument("--seed", type=int, default=7, help="emulator seed (default: %(default)s)")
    p.add_argument("--pre", type=float, default=1.0, metavar="S",
                   help="pre-trigger time kept, s (default: %(default)s)")
    p.add_argument("--post", type=float, default=4.0, metavar="S",
                   help="post-trigger time kept, s (default: %(default)s)")
    p.add_argument("-o", "--out-dir", type=Path, default=DEFAULT_OUT_DIR,
                   help="where the recording and results go (default: %(default)s)")
    return p


def _record(args: argparse.Namespace, path: Path) -> dict[str, Any]:
    """Emulator and recorder on one virtual channel; returns recorder and emulator facts."""
    import can

    from daq.emulator import EmulatorConfig, RigEmulator
    from daq.recorder import Recorder, TestMetadata, record_bus
    from daq.trigger import TriggerConfig

    channel = f"rigtwin-demo-{os.getpid()}"
    # realtime: a SCHED_FIFO sender where permitted, so the emulated nodes keep their rate
    # while the recorder shares the interpreter; the plan cache skips re-simulating a seed.
    config = EmulatorConfig(experiment=args.experiment, seed=args.seed,
                            pre_s=args.pre + 1.0, post_s=args.post + 0.5, realtime=True,
                            cache_dir=Path.home() / ".cache" / "rigtwin" / "emulator")
    trigger = TriggerConfig(source="any", pre_s=args.pre, post_s=args.post, max_triggers=1)
    meta = TestMetadata(test_id=config.test_id, experiment=args.experiment,
                        operator="rigtwin demo", notes=f"emulator seed {args.seed}")
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as rx_bus, \
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                    preserve_timestamps=True) as tx_bus:
        recorder = Recorder(path, metadata=meta, trigger=trigger, channel=channel,
                            config={"emulator": {"experiment": args.experiment,
                                                 "seed": args.seed}})
        with RigEmulator(tx_bus, config) as emulator:
            print(f"emulating {args.experiment} (seed {args.seed}) on virtual bus {channel!r}: "
                  f"{len(emulator.schedule)} frames over "
                  f"{config.pre_s + config.post_s:.1f} s ...", flush=True)
            stop = threading.Event()
            _ = emulator.schedule  # simulate the plant before the clock starts
            gc.freeze()  # the plan's objects need no collecting; keeps GC pauses short
            emulator.start()
            watchdog = threading.Timer(config.pre_s + config.post_s + 10.0, stop.set)
            watchdog.start()
            try:
                summary = record_bus(rx_bus, recorder, stop=stop, handle_signals=True)
            finally:
                watchdog.cancel()
                emulator.close()
            report = emulator.wait(timeout=5.0)
    if not summary.trigger_times_ns:
        raise DaqError(f"{path}: the release trigger never fired")
    print(summary.format())
    return {
        "frames": summary.frames,
        "dropped": summary.dropped,
        "trigger_t_ns": summary.trigger_times_ns[0],
        "release_t_ns": report.release_t_ns,
        "paths": [str(p) for p in summary.paths],
    }


def _zero_crossing_hz(t_s: np.ndarray, y: np.ndarray, window_s: float = 2.0) -> float:
    """Mean frequency from upward zero crossings of ``y`` about its final mean.

    Only the first ``window_s`` after release count: later the motion has died out (friction,
    inertial damping) and noise crossings would masquerade as a higher frequency.
    """
    y = y - np.mean(y[-max(len(y) // 5, 1):])
    y = y[t_s - t_s[0] <= window_s]
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    if len(up) < 2:
        return float("nan")
    return float((len(up) - 1) / (t_s[up[-1]] - t_s[up[0]]))


def _compare(path: Path, trigger_t_ns: int, post_s: float) -> dict[str, Any]:
    """Run the twin for the recorded test and set a few figures side by side."""
    from scipy.signal import butter, sosfiltfilt

    from daq.mcapio import iter_samples
    from twin.experiments import build_experiment
    from twin.modal import modal_analysis
    from twin.model import get_model
    from twin.solvers import solve

    status = [s for s in iter_samples(path, ["RIG_STATUS"]) if s.t_ns < trigger_t_ns]
    if not status:
        raise DaqError(f"{path}: no RIG_STATUS before the trigger; masses unknown")
    last = status[-1].values
    masses = (float(last["mass_left_kg"]), float(last["mass_right_kg"]))
    arm_m = float(last["arm_length_m"])
    strain = list(iter_samples(path, ["STRAIN"]))
    t_s = np.array([(s.t_ns - trigger_t_ns) * 1e-9 for s in strain])
    post = (t_s >= 0.0) & (t_s <= post_s)
    pre = t_s < 0.0

    system = get_model("rig")
    setup = build_experiment("mass-release-2", system, mass_left_kg=masses[0],
                             mass_right_kg=masses[1], arm_length_m=arm_m,
                             duration_s=post_s)
    t0 = time.perf_counter()
    result = solve(system, setup, solver="exact", t_eval_s=t_s[post].clip(0.0, post_s))
    wall_s = time.perf_counter() - t0
    shuffle_hz = next(m.frequency_hz for m in modal_analysis(system, setup.state0).modes
                      if m.frequency_hz > 0.1)

    sos = butter(4, 6.0, fs=1.0 / np.median(np.diff(t_s)), output="sos")  # keep the shuffle mode
    figures: dict[str, Any] = {}
    for channel, signal in (("axle_left", "axle_left_mV"), ("axle_right", "axle_right_mV"),
                            ("output_shaft", "output_shaft_mV")):
        mv = np.array([s.values[signal] for s in strain])
        sim = result.channels[f"twist_{channel}"]
        step_mv = float(np.mean(mv[pre]) - np.mean(mv[post][-200:]))
        step_rad = float(setup.theta0_rad @ _coeffs(system, f"twist_{channel}")
                         - np.mean(sim[-200:]))
        figures[channel] = {
            "measured_step_mV": step_mv,
            "simulated_step_rad": step_rad,
            "gauge_gain_mV_per_rad": step_mv / step_rad if step_rad else float("nan"),
            "measured_first_mode_hz": _zero_crossing_hz(t_s[post], sosfiltfilt(sos, mv[post])),
            "simulated_first_mode_hz": _zero_crossing_hz(t_s[post], sosfiltfilt(sos, sim)),
        }
    return {
        "masses_kg": masses,
        "arm_length_m": arm_m,
        "model_first_mode_hz": shuffle_hz,
        "solve_wall_s": wall_s,
        "simulated_impacts": [
            {"t_s": i.t_s, "element": i.element, "side": i.side,
             "rel_velocity_m_per_s": i.rel_velocity_m_per_s} for i in result.impacts
        ],
        "channels": figures,
        "npz": result,
    }


def _coeffs(system: Any, name: str) -> np.ndarray:
    ch = system.channel(name)
    g = np.zeros(system.n_dof)
    for d, c in zip(ch.dofs, ch.coefficients, strict=True):
        g[d] += c
    return g


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        args.out_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = args.out_dir / f"demo-{stamp}.mcap"
        rec = _record(args, path)
        cmp = _compare(path, rec["trigger_t_ns"], args.post)
    except (DaqError, TwinError, OSError) as exc:
        print(f"rigtwin demo: error: {exc}", file=sys.stderr)
        return 1
    result = cmp.pop("npz")
    npz_path = path.with_suffix(".sim.npz")
    np.savez_compressed(npz_path, t_s=result.t_s, theta_rad=result.theta_rad,
                        **{f"{k}_rad": v for k, v in result.channels.items()})
    summary = {"recording": str(path), "experiment": args.experiment, "seed": args.seed,
               "recorder": rec, "twin": cmp}
    json_path = path.with_suffix(".summary.json")
    json_path.write_text(json.dumps(summary, indent=2, default=float) + "\n")

    print()
    print(f"twin vs recording (masses {cmp['masses_kg'][0]:.2f} / {cmp['masses_kg'][1]:.2f} kg, "
          f"arm {cmp['arm_length_m']:.3f} m, solved in {cmp['solve_wall_s'] * 1e3:.1f} ms):")
    print(f"  model first mode {cmp['model_first_mode_hz']:.3f} Hz")
    for name, f in cmp["channels"].items():
        print(f"  {name:<12} first mode measured {f['measured_first_mode_hz']:.3f} Hz, "
              f"simulated {f['simulated_first_mode_hz']:.3f} Hz; "
              f"gauge gain from the load step {f['gauge_gain_mV_per_rad']:.0f} mV/rad")
    impacts = cmp["simulated_impacts"]
    print(f"  simulated impacts: {len(impacts)}")
    for element in sorted({i["element"] for i in impacts}):
        mine = [i for i in impacts if i["element"] == element]
        fastest = max(abs(i["rel_velocity_m_per_s"]) for i in mine)
        sides = sorted({i["side"] for i in mine})
        print(f"    {element:<13} {len(mine):3d} between {mine[0]['t_s']:.3f} and "
              f"{mine[-1]['t_s']:.3f} s, flank(s) {', '.join(f'{s:+d}' for s in sides)}, "
              f"fastest closing {fastest * 1e3:.2f} mm/s")
    print()
    print(f"recording:  {path}   (inspect: rigtwin info {path})")
    print(f"simulation: {npz_path}")
    print(f"summary:    {json_path}")
    return 0
