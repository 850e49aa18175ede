"""A TestRun for the dashboard tests, built from a real twin simulation of experiment II.

'Measured' is the simulation scaled by 1.08, shifted by 0.4 ms (so the two lines do not sit on
top of each other in the viewer) plus seeded noise; before the release the measured twist holds
its loaded value and the simulated arrays are NaN, as in a replayed recording.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from twin.analysis.comparison import Comparison
from twin.analysis.testrun import ACCEL_SIGNALS, TWIST_CHANNELS, MarkedEvent, SimImpact, TestRun
from twin.experiments.registry import ExperimentSetup, build_experiment
from twin.model.system import System
from twin.powertrain.models import get_model
from twin.solvers.integrate import SimulationResult, solve

FS_HZ = 2000.0
PRE_S = 0.25
DURATION_S = 1.5
RELEASE_T_NS = 1_781_000_000_000_000_000  # 2026-06 in ns since the epoch, like a recording
GAIN_MV_PER_RAD = 250.0
FloatArray = NDArray[np.float64]
OFFSET_MV = 1.5


def comparison() -> Comparison:
    """Read from a dict shaped like the summary's (guide's issue-4 contract)."""
    side = {"half_cycle_t_s": [0.35, 0.7], "half_cycle_hz": [1.40, 1.43],
            "cycle_t_s": [0.7], "cycle_damping_ratio": [0.12],
            "mean_hz": 1.415, "mean_damping_ratio": 0.12}
    lash_side = {"crossings": [], "count": {"parking_pawl": 1, "final_drive": 2},
                 "first_separation_t_s": 0.251, "double_sided": False}
    return Comparison.from_dict({
        "windows_s": [1.0, 1.4],
        "channels": {ch: {"nrmse": {"1.0": 0.0512 + 0.01 * i, "1.4": 0.0834 + 0.01 * i}}
                     for i, ch in enumerate(TWIST_CHANNELS)},
        "first_mode": {"model_hz": 1.439, "signal": "axle_left", "measured": side,
                       "simulated": dict(side, mean_hz=1.444)},
        "axle_mode": {ch: {"measured": {"hz": 17.0, "damping_ratio": 0.05},
                           "simulated": {"hz": 17.2, "damping_ratio": 0.048},
                           "model_hz": 17.1} for ch in ("axle_left", "axle_right")},
        "lash": {"measured": lash_side, "simulated": lash_side},
    })


@dataclass(frozen=True)
class SimulatedGrid:
    """Experiment II simulated by the twin on a measured-like grid (NaN before the release)."""

    system: System
    setup: ExperimentSetup
    result: SimulationResult
    t_s: FloatArray  # (n,) from the release, starting pre_s before it
    t_ns: NDArray[np.int64]  # (n,)
    after: NDArray[np.bool_]  # (n,) at or after the release
    simulated_rad: dict[str, FloatArray]  # channel -> (n,)
    gaps_m: dict[str, FloatArray]  # clearance -> (n,)
    impacts: tuple[SimImpact, ...]


def simulated_grid(pre_s: float, duration_s: float, fs_hz: float,
                   release_t_ns: int) -> SimulatedGrid:
    system = get_model("rig")
    setup = build_experiment("mass-release-2", system, duration_s=duration_s)
    t_s = np.arange(-round(pre_s * fs_hz), round(duration_s * fs_hz)) / fs_hz
    after = t_s >= 0.0
    res = solve(system, setup, t_eval_s=t_s[after])
    n = t_s.size
    sim: dict[str, FloatArray] = {}
    for ch in TWIST_CHANNELS:
        sim[ch] = np.full(n, np.nan)
        sim[ch][after] = res.channels["twist_" + ch]
    gaps: dict[str, FloatArray] = {}
    for name in res.clearance_names:
        gaps[name] = np.full(n, np.nan)
        gaps[name][after] = res.gap(name)
    impacts = tuple(SimImpact(release_t_ns + round(i.t_s * 1e9), i.element, i.side,
                              i.rel_velocity_m_per_s) for i in res.impacts)
    return SimulatedGrid(system, setup, res, t_s,
                         release_t_ns + np.round(t_s * 1e9).astype(np.int64), after, sim, gaps,
                         impacts)


def synthetic_run() -> TestRun:
    grid = simulated_grid(PRE_S, DURATION_S, FS_HZ, RELEASE_T_NS)
    system, setup, res, t_s, t_ns = grid.system, grid.setup, grid.result, grid.t_s, grid.t_ns
    after, sim, gaps, impacts = grid.after, grid.simulated_rad, grid.gaps_m, grid.impacts
    rng = np.random.default_rng(7)
    n = t_s.size
    meas: dict[str, np.ndarray] = {}
    for ch in TWIST_CHANNELS:
        shifted = np.interp(t_s - 4e-4, t_s[after], sim[ch][after])  # holds s[0] before release
        meas[ch] = 1.08 * shifted + rng.normal(0.0, 2e-5, n)
    accel = {sig: np.sin(2 * np.pi * (5.0 + k) * t_s) * (k + 1) for k, sig in
             enumerate(ACCEL_SIGNALS)}
    calibration = {"channels": {ch: {"channel": ch, "signal": f"{ch}_mV",
                                     "offset_mv": OFFSET_MV,
                                     "gain_mv_per_rad": GAIN_MV_PER_RAD, "source": "load step"}
                                for ch in TWIST_CHANNELS}}
    return TestRun(
        test_id="T-0007", experiment="mass-release-2", source="synthetic (rig model, exact)",
        model="rig", release_t_ns=RELEASE_T_NS, trigger_t_ns=RELEASE_T_NS - 12_000_000,
        t_ns=t_ns,
        measured_mv={ch: GAIN_MV_PER_RAD * meas[ch] + OFFSET_MV for ch in TWIST_CHANNELS},
        measured_rad=meas, simulated_rad=sim, gaps_m=gaps,
        lash_m={c.name: c.lash_m for c in system.clearances},
        accel_t_ns=t_ns, accel_measured=accel, accel_simulated={},
        impacts=impacts,
        events=(MarkedEvent(RELEASE_T_NS - 12_000_000, "trigger", "armed, threshold"),
                MarkedEvent(RELEASE_T_NS, "release", "bar accelerometer onset"),
                MarkedEvent(RELEASE_T_NS + 800_000_000, "gaps", "3 frames lost")),
        calibration=calibration, comparison=comparison(),
        setup={**setup.parameters, "solver": res.solver},
    )


def rerun_analytics_off(tmp: Path, rerun_exe: Path) -> dict[str, str]:
    """Point rerun's config/data dirs at ``tmp`` and disable analytics there.

    RERUN_ANALYTICS=0 is not honoured by the viewer binary; its config file is. Returns the
    variables to set (callers put them into os.environ with monkeypatch).
    """
    env = {"XDG_CONFIG_HOME": str(tmp / "config"), "XDG_DATA_HOME": str(tmp / "data"),
           "RERUN_ANALYTICS": "0"}
    subprocess.run([str(rerun_exe), "analytics", "disable"], env={**os.environ, **env},
                   check=True, capture_output=True, timeout=30)
    return env
