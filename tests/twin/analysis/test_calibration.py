"""twin.analysis.calibration: the nominal map, file round trips and errors, calibration from the
load step."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from emulator.sensors import SensorParams
from twin.analysis.calibration import (
    NOMINAL_PATH,
    SensorMap,
    calibrate_at_rest,
    calibrate_from_load_step,
    load_sensor_map,
    nominal_sensor_map,
)
from twin.analysis.measured import MeasuredTest, SignalBlock, load_measured
from twin.analysis.testrun import STRAIN_SIGNALS, TWIST_CHANNELS
from twin.errors import ExperimentError, ParameterError
from twin.experiments.registry import build_experiment
from twin.model.system import System
from twin.powertrain.models import get_model

RECORDINGS = Path(__file__).resolve().parents[3] / "recordings"


@pytest.fixture(scope="module")
def rig() -> System:
    return get_model("rig")


def test_nominal_map_holds_the_datasheet_gains_the_rig_is_built_with() -> None:
    m = nominal_sensor_map()
    os_gain, left_gain, right_gain = SensorParams().strain_gain_mv_per_rad
    assert m.calibration("output_shaft").gain_mv_per_rad == os_gain
    assert m.calibration("axle_left").gain_mv_per_rad == left_gain
    assert m.calibration("axle_right").gain_mv_per_rad == right_gain
    assert {c.signal for c in m.channels.values()} == set(STRAIN_SIGNALS.values())
    assert m.accel["pinion_tangential_m_per_s2"].dof == "fd_pinion"
    assert m.with_arm(0.55).accel["bar_left_m_per_s2"].radius_m == 0.55
    assert m.with_arm(0.55).accel["pinion_tangential_m_per_s2"].radius_m == 0.040


def test_to_rad_and_to_mv_are_inverse() -> None:
    m = SensorMap.from_dict({"channels": {
        ch: {"gain_mv_per_rad": 1000.0 + i, "offset_mv": 0.25 * i}
        for i, ch in enumerate(TWIST_CHANNELS)}})
    rad = np.linspace(-0.01, 0.02, 7)
    for ch in TWIST_CHANNELS:
        mv = m.to_mv(ch, rad)
        c = m.calibration(ch)
        assert np.allclose(mv, c.offset_mv + c.gain_mv_per_rad * rad, rtol=0, atol=1e-12)
        assert np.allclose(m.to_rad(ch, mv), rad, rtol=0, atol=1e-15)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    m = nominal_sensor_map()
    m = replace(m, channels={k: replace(c, offset_mv=0.125, gain_mv_per_rad=1234.5 + len(k))
                             for k, c in m.channels.items()},
                info={"method": "test", "pre_window_s": [-0.5, -0.005]})
    p = m.save(tmp_path / f"map{suffix}")
    back = load_sensor_map(p)
    assert back.to_dict() == m.to_dict()


def _bad(tmp_path: Path, text: str, suffix: str = ".toml") -> Path:
    p = tmp_path / f"bad{suffix}"
    p.write_text(text)
    return p


def _nominal_text() -> str:
    return NOMINAL_PATH.read_text()


@pytest.mark.parametrize(("edit", "key"), [
    (lambda s: s.replace("gain_mv_per_rad = 1200.0       # datasheet: axle torque bridge",
                         "gain_mv_per_rad = 0.0 #"), "channels.axle_left.gain_mv_per_rad"),
    (lambda s: s.replace("gain_mv_per_rad = 5000.0", 'gain_mv_per_rad = "big"'),
     "channels.output_shaft.gain_mv_per_rad"),
    (lambda s: s.replace("radius_m = 0.040", "radius_m = -1.0"),
     "accel.pinion_tangential_m_per_s2.radius_m"),
    (lambda s: s.replace("[channels.axle_right]", "[channels.axle_middle]"),
     "channels.axle_middle"),
    (lambda s: s.replace('dof = "fd_pinion"', ""), "accel.pinion_tangential_m_per_s2.dof"),
])
def test_bad_file_names_file_and_key(tmp_path: Path, edit, key: str) -> None:  # type: ignore[no-untyped-def]
    text = edit(_nominal_text())
    assert text != _nominal_text()
    p = _bad(tmp_path, text)
    with pytest.raises(ParameterError) as info:
        load_sensor_map(p)
    assert str(p) in str(info.value) and key in str(info.value)


def test_missing_gain_missing_channel_syntax_and_missing_file(tmp_path: Path) -> None:
    d = nominal_sensor_map().to_dict()
    del d["channels"]["axle_right"]["gain_mv_per_rad"]
    p = _bad(tmp_path, json.dumps(d), ".json")
    with pytest.raises(ParameterError, match=r"bad\.json: channels\.axle_right\.gain_mv_per_rad"):
        load_sensor_map(p)
    d = nominal_sensor_map().to_dict()
    del d["channels"]["output_shaft"]
    p = _bad(tmp_path, json.dumps(d), ".json")
    with pytest.raises(ParameterError, match=r"bad\.json: channels: missing output_shaft"):
        load_sensor_map(p)
    p = _bad(tmp_path, "[channels\nx = ")
    with pytest.raises(ParameterError, match=r"bad\.toml: not valid TOML"):
        load_sensor_map(p)
    with pytest.raises(ParameterError, match=r"absent\.toml: no such sensor map file"):
        load_sensor_map(tmp_path / "absent.toml")
    p = _bad(tmp_path, '{"channels": ', ".json")
    with pytest.raises(ParameterError, match=r"bad\.json: not valid JSON"):
        load_sensor_map(p)
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'source = "caf\xe9"\n')
    with pytest.raises(ParameterError, match=r"latin1\.toml: not a UTF-8 text file \(byte 13"):
        load_sensor_map(p)


# -- calibration ------------------------------------------------------------------------------


def _model_twist(system: System, torque: np.ndarray, channel: str) -> float:
    """Static twist with both lashes closed on the loaded flank, solved directly (K_s theta =
    T + T_delta): independent of twin.experiments.registry' state search."""
    state = (1, 1)
    theta = np.asarray(np.linalg.solve(system.contact_stiffness(state),
                                        torque + system.contact_offset_torque(state)),
                       dtype=np.float64)
    return float(system.channel("twist_" + channel).evaluate(theta))


def _synthetic(rig: System, gains: dict[str, float], offsets: dict[str, float]) -> MeasuredTest:
    """A test whose bridges read exactly offset + gain x the model's static twists (a step at
    t = 0, no oscillation)."""
    s = build_experiment("mass-release-2", rig)
    t_ns = (np.arange(-2000, 6000) * 500_000).astype(np.int64)
    after = t_ns >= 0
    vals = {}
    for ch in TWIST_CHANNELS:
        tw = np.where(after, _model_twist(rig, s.torque_after_nm, ch),
                      _model_twist(rig, s.torque_before_nm, ch))
        vals[STRAIN_SIGNALS[ch]] = offsets[ch] + gains[ch] * tw
    block = SignalBlock("STRAIN", t_ns, vals)
    return MeasuredTest("synthetic", "1", "mass-release-2", None, 0, (20.0, 20.0), 0.6,
                        {"STRAIN": block}, (), {})


def test_load_step_recovers_gain_and_offset_exactly(rig: System) -> None:
    gains = {"axle_left": 1180.0, "axle_right": 1215.0, "output_shaft": 5120.0}
    offsets = {"axle_left": 0.2, "axle_right": -0.3, "output_shaft": 0.05}
    m = _synthetic(rig, gains, offsets)
    cal = calibrate_from_load_step(m, rig, build_experiment("mass-release-2", rig))
    for ch in TWIST_CHANNELS:
        c = cal.calibration(ch)
        assert c.gain_mv_per_rad == pytest.approx(gains[ch], rel=1e-9)
        assert c.offset_mv == pytest.approx(offsets[ch], abs=1e-9)
        assert c.source == "load step"
    d = cal.to_dict()
    assert d["info"]["method"] == "load step"
    json.dumps(d, allow_nan=False)


@pytest.mark.parametrize("name", ["mass-release-1", "mass-release-2"])
def test_load_step_on_recordings_matches_a_recomputation(rig: System, name: str) -> None:
    m = load_measured(RECORDINGS / f"{name}.mcap")
    setup = build_experiment(m.experiment, rig, mass_left_kg=m.masses_kg[0],
                             mass_right_kg=m.masses_kg[1], arm_length_m=m.arm_length_m)
    cal = calibrate_from_load_step(m, rig, setup)
    pre, post = cal.info["pre_window_s"], cal.info["post_window_s"]
    assert pre[1] < 0 < post[0] and post[1] <= m.t_s("STRAIN")[-1] + 1e-9
    t = m.t_s("STRAIN")
    for ch in TWIST_CHANNELS:
        v = m.block("STRAIN").signal(STRAIN_SIGNALS[ch])
        m_pre = v[(t >= pre[0]) & (t <= pre[1])].mean()
        m_post = v[(t >= post[0]) & (t <= post[1])].mean()
        before = _model_twist(rig, setup.torque_before_nm, ch)
        after = _model_twist(rig, setup.torque_after_nm, ch)
        gain = (m_pre - m_post) / (before - after)
        c = cal.calibration(ch)
        assert c.gain_mv_per_rad == pytest.approx(gain, rel=1e-9)
        assert c.offset_mv == pytest.approx(m_pre - gain * before, abs=1e-9)
        # within 15 % of the datasheet: the load step divides by the twin's static twist, and
        # the emulator's own plant (other lumping, spline lash, stiffening tyre, a seeded rig)
        # differs from the twin's stiffness by up to ~10 %: the model dependence of issue 14
        nominal = nominal_sensor_map().calibration(ch).gain_mv_per_rad
        assert abs(c.gain_mv_per_rad / nominal - 1) < 0.15


def test_no_load_step_is_an_error_and_rest_calibration_keeps_nominal_gains(rig: System) -> None:
    m = load_measured(RECORDINGS / "rocking.mcap")
    setup = build_experiment("rocking", rig)
    with pytest.raises(ExperimentError, match="releases no load"):
        calibrate_from_load_step(m, rig, setup)
    cal = calibrate_at_rest(m, rig, setup)
    nominal = nominal_sensor_map()
    t = m.t_s("STRAIN")
    post = cal.info["post_window_s"]
    for ch in TWIST_CHANNELS:
        c = cal.calibration(ch)
        assert c.gain_mv_per_rad == nominal.calibration(ch).gain_mv_per_rad
        v = m.block("STRAIN").signal(STRAIN_SIGNALS[ch])
        rest = v[(t >= post[0]) & (t <= post[1])].mean()
        expect = rest - c.gain_mv_per_rad * _model_twist(rig, setup.torque_after_nm, ch)
        assert c.offset_mv == pytest.approx(expect, abs=1e-9)


def test_short_recording_is_refused(rig: System) -> None:
    m = _synthetic(rig, dict.fromkeys(TWIST_CHANNELS, 1000.0), dict.fromkeys(TWIST_CHANNELS, 0.0))
    blk = m.blocks["STRAIN"]
    keep = blk.t_ns < 600_000_000
    short = replace(m, blocks={"STRAIN": SignalBlock("STRAIN", blk.t_ns[keep],
                                                     {k: v[keep] for k, v in blk.values.items()})})
    with pytest.raises(ExperimentError, match=r"ends 0\.60 s after the release"):
        calibrate_from_load_step(short, rig, build_experiment("mass-release-2", rig))
