"""``rigtwin live`` on the real Linux SocketCAN stack (vcan0 in the QEMU VM).

Scenario ``live`` of vm_driver.py: the emulator at 0.05x on vcan0, ``rigtwin live`` recording
with the trigger armed, running the twin and writing the dashboard to an .rrd. Judged here: the
recording read with the plain mcap reader (tests/vm/vmcheck.py), the simulated samples the
command saved, and the same twin run offline on the host over the recorded file.
"""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np
import pytest

from tests.twin._roundoff import restart_tol
from tests.vm.conftest import VmRun
from tests.vm.vmcheck import read_recording
from twin.analysis.testrun import TWIST_CHANNELS
from twin.live.online import OnlineConfig, OnlineTwin, replay_online
from twin.powertrain.models import get_model

pytestmark = pytest.mark.vm


def test_live_twin_follows_every_sample_over_vcan0(vm_run: VmRun,
                                                   record_property: Callable[[str, object], None]
                                                   ) -> None:
    sc = vm_run.scenario("live")
    assert sc.result["emulate_returncode"] == 0, sc.result["emulate"]["stderr"]
    assert sc.result["live_returncode"] == 0, sc.result["live"]["stderr"]
    rec = read_recording(sc.path("mcap"))
    triggers = [e for e in rec.events if e["kind"] == "trigger"]
    assert len(triggers) == 1
    trigger_ns = int(triggers[0]["timestamp_ns"])
    strain_t = np.array([int(s["timestamp_ns"]) for s in rec.signals["STRAIN"]])
    after = strain_t[strain_t > trigger_ns]
    assert after.size >= 100, "too little recorded after the trigger to judge"
    sim = np.load(sc.path("sim"))
    sim_t = sim["t_ns"][sim["simulated"]]
    missing = after[~np.isin(after, sim_t)]
    assert missing.size == 0, f"{missing.size} recorded samples after the trigger not simulated"
    summary = json.loads(sc.path("summary").read_text())
    (test,) = summary["tests"]
    assert test["refined_by"] == "accel onset" and test["masses_kg"] == [20.0, 20.0]
    assert summary["time_scale"] == pytest.approx(sc.result["rate_scale"])
    # the VM's twin computed what the host's computes from the same recording
    offline = replay_online(sc.path("mcap"), OnlineTwin(config=OnlineConfig(
        time_scale=summary["time_scale"], duration_s=1.0)))
    assert offline.release is not None and offline.release.t_ns == test["release_t_ns"]
    common, i_vm, i_host = np.intersect1d(sim_t, offline.t_ns[offline.simulated],
                                          return_indices=True)
    assert common.size >= after.size
    # other chunks (the live twin steps as samples arrive, offline every 64 STRAIN samples) and
    # another CPU's round-off: bounded by the restart count and the impacts' amplification
    lag = summary["lag"]
    restarts = int(lag["steps"]) + int(np.count_nonzero(offline.simulated)) // 64 + 1
    tol = restart_tol(get_model("rig"), 1.0, restarts, mass_kg=20.0,
                      arm_length_m=float(test["arm_length_m"]))
    for ch in TWIST_CHANNELS:
        a = sim[f"simulated_rad_{ch}"][sim["simulated"]][i_vm]
        b = offline.simulated_rad[ch][offline.simulated][i_host]
        assert np.max(np.abs(a - b)) <= tol * np.max(np.abs(b)), ch
    assert lag["samples"] == sim_t.size == sim["lag_ms"].size
    record_property("live_lag_ms", {k: lag[k] for k in ("samples", "p50_ms", "p99_ms",
                                                         "max_ms")})
    print(f"\nlive over vcan0 in the VM (TCG, 0.05x): lag p50 {lag['p50_ms']:.1f} ms, "
          f"p99 {lag['p99_ms']:.1f} ms, max {lag['max_ms']:.1f} ms over {lag['samples']} "
          f"samples; CPU {summary['cpu']}")
    if (sc.dir / "live.rrd").is_file():
        dashboard = pytest.importorskip("tests.twin.views.test_dashboard")
        series, _static, _events = dashboard.read_rrd(sc.dir / "live.rrd")
        for ch in TWIST_CHANNELS:
            np.testing.assert_array_equal(series[f"/simulated/{ch}"].recorded_ns, sim_t)
