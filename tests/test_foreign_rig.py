"""A rig that is not ours, end to end: its own DBC (other ids, names, units and scaling, an
extended id, no status message, no counters), a rig file mapping it, ``rigtwin replay --rig``.

The foreign recording is the shipped mass-release-2 recording's decoded STRAIN and ACCEL
samples re-encoded by cantools into the foreign DBC (strain in µV, accelerometers in g), fed
frame by frame at the original sample times into :class:`daq.recorder.Recorder` with that DBC.
The foreign file has no RIG_STATUS, no trigger/release event and no counters, so the replay
must take masses, arm and test type from the command line, find the release in the data and
still reproduce the original's release and twist figures. Tolerances: the release to one
2 kHz sample (0.5 ms); gains, NRMSE and first-mode figures to the re-quantisation (0.5 µV on
~10 mV levels and 0.001 g on the accelerometers: relative 1e-3).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import cantools
import numpy as np
import pytest

from daq.bus import RxMessage
from daq.codec import Codec, load_dbc
from daq.mcapinfo import read_info
from daq.mcapio import iter_events, iter_samples
from daq.readers import open_source
from daq.recorder import Recorder
from daq.schema import DEFAULT_DBC
from emulator.rig import EmulatorConfig
from rigtwin.cli import main
from twin.analysis.measured import load_measured
from twin.analysis.replay import run_against_twin
from twin.analysis.rigfile import load_rig
from twin.analysis.rigframes import RigTranslator, SampleMapper
from twin.analysis.testrun import TWIST_CHANNELS
from twin.analysis.testrun import TestRun as Run
from twin.analysis.testsheet import TestFacts

REPO = Path(__file__).resolve().parents[1]
ORIGINAL = REPO / "recordings" / "mass-release-2.mcap"
G = 9.80665

FOREIGN_DBC = """VERSION ""

NS_ :

BS_:

BU_: AMP LOGGER

BO_ 1281 GAUGES: 8 AMP
 SG_ ch_a_uV : 0|24@1- (0.5,0) [-4194304|4194303.5] "uV" LOGGER
 SG_ ch_b_uV : 24|24@1- (0.5,0) [-4194304|4194303.5] "uV" LOGGER

BO_ 2566848528 SHAFT_TQ: 4 AMP
 SG_ shaft_uV : 0|32@1- (0.25,0) [-536870912|536870911.75] "uV" LOGGER

BO_ 1536 ACC_G: 6 AMP
 SG_ wheel_l_g : 0|16@1- (0.001,0) [-32.768|32.767] "g" LOGGER
 SG_ wheel_r_g : 16|16@1- (0.001,0) [-32.768|32.767] "g" LOGGER
 SG_ nose_g : 32|16@1- (0.001,0) [-32.768|32.767] "g" LOGGER
"""

# shunt calibrations of two gauges (the output shaft left to the load step): gains and offsets
# in mV; any values do, the twist must follow them exactly
SHUNT = {"axle_left": (1150.0, 0.25), "axle_right": (1250.0, -0.5)}


def foreign_rig_text(dbc: str, *, gauges: bool) -> str:
    text = f"""name = "foreign test rig"
dbc = "{dbc}"

[signals]
axle_left = {{ signal = "GAUGES.ch_a_uV", factor = 0.001 }}
axle_right = {{ signal = "GAUGES.ch_b_uV", factor = 0.001 }}
output_shaft = {{ signal = "SHAFT_TQ.shaft_uV", factor = 0.001 }}
bar_left = {{ signal = "ACC_G.wheel_l_g", factor = {G} }}
bar_right = {{ signal = "ACC_G.wheel_r_g", factor = {G} }}
pinion = {{ signal = "ACC_G.nose_g", factor = {G} }}

[sample_rate_hz]
GAUGES = 2000.0
SHAFT_TQ = 2000.0
ACC_G = 2000.0
"""
    if gauges:
        for ch, (gain, off) in SHUNT.items():
            text += (f"\n[gauges.{ch}]\ngain_mv_per_rad = {gain}\noffset_mv = {off}\n"
                     'source = "shunt"\n')
    return text


def _write_foreign(path: Path, dbc_path: Path) -> int:
    """Re-encode the original's STRAIN/ACCEL samples into the foreign DBC and record them;
    returns the number of frames."""
    db = cantools.database.load_string(FOREIGN_DBC, database_format="dbc", strict=True)
    gauges, shaft, acc = (db.get_message_by_name(n) for n in ("GAUGES", "SHAFT_TQ", "ACC_G"))
    frames: list[tuple[int, int, bytes, bool]] = []
    for s in iter_samples(ORIGINAL, ["STRAIN", "ACCEL"]):
        v = s.values
        if s.message == "STRAIN":
            frames.append((s.t_ns, gauges.frame_id, gauges.encode(
                {"ch_a_uV": v["axle_left_mV"] * 1e3, "ch_b_uV": v["axle_right_mV"] * 1e3}),
                False))
            frames.append((s.t_ns, shaft.frame_id,
                           shaft.encode({"shaft_uV": v["output_shaft_mV"] * 1e3}), True))
        else:
            frames.append((s.t_ns, acc.frame_id, acc.encode(
                {"wheel_l_g": v["bar_left_m_per_s2"] / G, "wheel_r_g": v["bar_right_m_per_s2"] / G,
                 "nose_g": v["pinion_tangential_m_per_s2"] / G}), False))
    frames.sort(key=lambda f: f[0])
    with Recorder(path, dbc=dbc_path, fsync=False) as rec:
        for t_ns, fid, data, ext in frames:
            msg = RxMessage(timestamp=t_ns * 1e-9, arbitration_id=fid, is_extended_id=ext,
                            data=data)
            msg.t_ns = t_ns
            rec.on_frame(msg)
    return len(frames)


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("foreign")
    (tmp / "amps.dbc").write_text(FOREIGN_DBC)
    (tmp / "foreign.toml").write_text(foreign_rig_text("amps.dbc", gauges=False))
    (tmp / "shunt.toml").write_text(foreign_rig_text("amps.dbc", gauges=True))
    n = _write_foreign(tmp / "drop.mcap", tmp / "amps.dbc")
    assert n > 10_000
    return tmp


@pytest.fixture(scope="module")
def original() -> Run:
    return run_against_twin(load_measured(ORIGINAL))


def test_foreign_recording_has_no_status_events_or_counters(foreign: Path) -> None:
    info = read_info(foreign / "drop.mcap")
    assert not any("RIG_STATUS" in t or "STRAIN" in t for t in info.channels)
    sample = next(iter_samples(foreign / "drop.mcap", ["GAUGES"]))
    assert sample.counter is None
    assert not [e for e in iter_events(foreign / "drop.mcap")
                if e.kind in ("release", "trigger")]


def test_replay_cli_on_the_foreign_rig_matches_the_original(
        foreign: Path, original: Run, capsys: pytest.CaptureFixture[str]) -> None:
    out = foreign / "drop.summary.json"
    code = main(["replay", str(foreign / "drop.mcap"), "--rig", str(foreign / "foreign.toml"),
                 "--mass-kg", "20", "--arm-m", "0.6", "--experiment", "mass-release-2",
                 "--test-id", "F-1", "--force"])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    # the report says what was given and how the release was found
    assert "from command line" in printed.out and "searched the whole recording" in printed.out
    summary = json.loads(out.read_text())
    assert summary["test_id"] == "F-1" and summary["experiment"] == "mass-release-2"
    prov = summary["setup"]["provenance"]
    assert prov["mass_left_kg"] == prov["arm_length_m"] == "command line"
    assert prov["release"].startswith("bar accelerometer onset")
    assert abs(summary["release_t_ns"] - original.release_t_ns) <= 500_000
    cmp0 = original.comparison
    assert cmp0 is not None
    for ch in TWIST_CHANNELS:
        gain = summary["calibration"]["channels"][ch]["gain_mv_per_rad"]
        assert gain == pytest.approx(original.calibration["channels"][ch]["gain_mv_per_rad"],
                                     rel=1e-3)
        nr = summary["comparison"]["channels"][ch]["nrmse"]["1.0"]
        assert nr == pytest.approx(cmp0.channels[ch].nrmse["1.0"], rel=1e-2, abs=1e-3)
    fm = summary["comparison"]["first_mode"]["measured"]
    assert cmp0.first_mode is not None and cmp0.first_mode.measured is not None
    assert fm["mean_hz"] == pytest.approx(cmp0.first_mode.measured.mean_hz, rel=1e-3)


def test_release_from_the_strain_step_when_no_accelerometer_is_mapped(
        foreign: Path, original: Run) -> None:
    text = foreign_rig_text("amps.dbc", gauges=False)
    text = "\n".join(line for line in text.splitlines() if "ACC_G." not in line)
    (foreign / "strains.toml").write_text(text)
    m = load_measured(foreign / "drop.mcap", rig=load_rig(foreign / "strains.toml"),
                      facts=TestFacts(experiment="mass-release-2"))
    assert "ACCEL" not in m.blocks and m.release_method == "strain departure"
    # the quadratic back-extrapolation of a load step agrees with the knock to a 2 kHz sample
    # (as on the shipped recordings, tests/twin/analysis/test_measured.py)
    assert abs(m.release_t_ns - original.release_t_ns) <= 500_000
    assert m.provenance["mass_left_kg"] == "not given (experiment default)"


def test_shunt_gauges_from_the_rig_file_set_the_twist(foreign: Path) -> None:
    rig = load_rig(foreign / "shunt.toml")
    facts = TestFacts(mass_left_kg=20.0, mass_right_kg=20.0, arm_length_m=0.6,
                      experiment="mass-release-2")
    m = load_measured(foreign / "drop.mcap", rig=rig, facts=facts)
    run = run_against_twin(m, gauges=dict(rig.gauges))
    cal = run.calibration["channels"]
    for ch, (gain, off) in SHUNT.items():
        assert cal[ch]["source"] == "shunt"
        mv = m.block("STRAIN").signal(f"{ch}_mV")
        np.testing.assert_allclose(run.measured_rad[ch], (mv - off) / gain, rtol=1e-12)
    assert cal["output_shaft"]["source"] == "load step"
    info = run.calibration["info"]
    assert info["method"] == "rig file" and info["fallback_channels"] == ["output_shaft"]
    assert info["model_dependent"] is True


def test_translated_frames_decode_back_to_the_shipped_values(foreign: Path) -> None:
    """Emulator side (shipped frames -> the rig's DBC) and live side (the rig's samples ->
    the canonical layout) round trip against cantools' decode of the shipped frames."""
    rig = load_rig(foreign / "foreign.toml")
    translator, mapper, codec = RigTranslator(rig), SampleMapper(rig), Codec(rig.dbc_path)
    shipped = load_dbc(DEFAULT_DBC)
    want: dict[str, list[dict[str, float]]] = {"STRAIN": [], "ACCEL": []}
    got: dict[str, list[dict[str, float]]] = {"STRAIN": [], "ACCEL": [], "RIG_STATUS": []}
    with open_source(ORIGINAL) as src:
        for k, (t_ns, msg) in enumerate(src.bus_frames()):
            if k == 3000:
                break
            name = shipped.get_message_by_frame_id(msg.arbitration_id).name
            if name in want:
                want[name].append(shipped.decode_message(msg.arbitration_id, msg.data))
            for out in translator.translate(msg):
                sample, _ = codec.decode(out.arbitration_id, bytes(out.data), t_ns,
                                         out.is_extended_id)
                assert sample is not None and sample.counter is None
                for c in mapper.map(sample):
                    got[c.message].append(c.values)
    assert not got["RIG_STATUS"]  # the rig has no status message: nothing sent
    assert len(got["STRAIN"]) == len(want["STRAIN"]) > 500
    for w, g in zip(want["STRAIN"], got["STRAIN"], strict=True):
        for sig in ("axle_left_mV", "axle_right_mV"):
            assert g[sig] == pytest.approx(w[sig], abs=0.5e-3 / 2 + 1e-12)  # 0.5 µV steps
    # the output shaft comes in its own frame after the gauges' one: held, one sample old
    for w, g in zip(want["STRAIN"][:-1], got["STRAIN"][1:], strict=True):
        assert g["output_shaft_mV"] == pytest.approx(w["output_shaft_mV"], abs=0.25e-3 / 2 + 1e-12)
    for w, g in zip(want["ACCEL"], got["ACCEL"], strict=True):
        for sig in ("bar_left_m_per_s2", "pinion_tangential_m_per_s2"):
            assert g[sig] == pytest.approx(w[sig], abs=0.001 * G / 2 + 1e-9)  # 0.001 g steps


# ------------------------------------------------------------------ the emulator and live twin
RENAMES = {  # the shipped DBC with other ids and names, counters and status kept
    r"\b272\b": "1040", r"\b288\b": "1056", r"\b768\b": "1280",
    r"\bSTRAIN\b": "GAUGES", r"\bACCEL\b": "ACC", r"\bRIG_STATUS\b": "CTRL",
    r"\baxle_left_mV\b": "left_mV", r"\bbar_left_m_per_s2\b": "bar_l",
    r"\bmagnet_left\b": "hold_l", r"\bmass_left_kg\b": "m_l",
}


def test_live_twin_runs_on_a_renamed_rig(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """``rigtwin live --rig``: the emulator speaks the renamed DBC (TranslatingBus), the
    recorder decodes and triggers with it, the twin reads it through the rig's mapping."""
    from can import Bus

    from rigtwin.commands import live
    from tests.test_live_cli import SCALE, _emulate_when_listening
    from twin.analysis.rigframes import TranslatingBus

    text = DEFAULT_DBC.read_text()
    for pat, new in RENAMES.items():
        text = re.sub(pat, new, text)
    (tmp_path / "renamed.dbc").write_text(text)
    shipped = load_rig(REPO / "twin" / "analysis" / "rigs" / "shipped.toml")
    lines = ['dbc = "renamed.dbc"', "[signals]"]
    for key, ref in shipped.signals.items():
        msg, sig = ref.message, ref.signal
        for pat, new in RENAMES.items():
            msg, sig = re.sub(pat, new, msg), re.sub(pat, new, sig)
        lines.append(f'{key} = "{msg}.{sig}"')
    (tmp_path / "renamed.toml").write_text("\n".join(lines) + "\n")
    rig = load_rig(tmp_path / "renamed.toml")
    assert not rig.is_canonical
    channel = f"live-rig-{os.getpid()}"
    cfg = EmulatorConfig(experiment="mass-release-2", seed=9, pre_s=0.45, post_s=0.5,
                         rate_scale=SCALE)
    rates = [a for m in ("GAUGES", "ACC") for a in ("--sample-rate", f"{m}={2000 * SCALE:g}")]
    rates += ["--sample-rate", f"CTRL={50 * SCALE:g}"]
    argv = ["-i", "virtual", "-c", channel, "-o", str(tmp_path / "live.mcap"), "--pre", "1.0",
            "--post", "1.6", "--max-triggers", "1", "--duration", "30", "--rig",
            str(tmp_path / "renamed.toml"), "--summary-json", str(tmp_path / "summary.json"),
            "-q", *rates]
    with Bus(interface="virtual", channel=channel, receive_own_messages=False,
             preserve_timestamps=True) as tx:
        emu = _emulate_when_listening(TranslatingBus(tx, rig), channel, cfg)
        try:
            code = live.main(argv)
        finally:
            emu.close()
    assert code == 0, capsys.readouterr().err
    summary = json.loads((tmp_path / "summary.json").read_text())
    (test,) = summary["tests"]
    assert test["masses_kg"] == [20.0, 20.0] and test["experiment"] == "mass-release-2"
    assert test["refined_by"] == "accel onset"
    info = read_info(tmp_path / "live.mcap")
    assert "/signals/GAUGES" in info.channels and "/signals/STRAIN" not in info.channels
    assert info.dropped_total == 0  # the translator's counters count +1 per frame
    assert summary["simulated_samples"] > 300


@pytest.mark.parametrize(("knock_g", "fires"), [(5.5, True), (4.8, False)])
def test_accel_trigger_threshold_is_in_the_rigs_unit(foreign: Path, knock_g: float,
                                                     fires: bool) -> None:
    """50 m/s^2 is 5.099 g: the recorder's accel trigger on the rig's g-signals fires on a
    5.5 g knock and not on 4.8 g."""
    from daq.trigger import TriggerConfig
    from rigtwin.commands._common import rig_trigger_fields

    rig = load_rig(foreign / "foreign.toml")
    names = rig_trigger_fields(rig, 50.0)
    assert names["accel_message"] == "ACC_G" and names["accel_signals"] == ("wheel_l_g",
                                                                          "wheel_r_g")
    assert names["accel_threshold_m_per_s2"] == pytest.approx(50.0 / G)
    trigger = TriggerConfig(source="accel", pre_s=0.01, post_s=0.01, max_triggers=1, **names)
    db = cantools.database.load_string(FOREIGN_DBC, database_format="dbc", strict=True)
    acc = db.get_message_by_name("ACC_G")
    t0 = 1_800_000_000_000_000_000
    out = foreign / f"trig-{knock_g}.mcap"
    with Recorder(out, dbc=rig.dbc_path, trigger=trigger, fsync=False, force=True) as rec:
        for k in range(200):
            a = knock_g if k == 100 else 0.0
            msg = RxMessage(timestamp=0.0, arbitration_id=acc.frame_id, is_extended_id=False,
                            data=acc.encode({"wheel_l_g": a, "wheel_r_g": 0.0, "nose_g": 0.0}))
            msg.t_ns = t0 + k * 500_000
            rec.on_frame(msg)
        summary = rec.close()
    assert bool(summary.trigger_times_ns) is fires


def test_a_blf_of_the_foreign_rig_imports_and_exports_with_its_rig_file(
        foreign: Path, tmp_path: Path) -> None:
    rig = foreign / "foreign.toml"
    blf = tmp_path / "drop.blf"
    assert main(["export", str(foreign / "drop.mcap"), "-o", str(blf)]) == 0
    # a CAN log decodes with the rig file's DBC: the same signals as the recording made live
    csv = tmp_path / "gauges.csv"
    assert main(["export", str(blf), "-o", str(csv), "--signals", "--message", "GAUGES",
                 "--rig", str(rig)]) == 0
    header = csv.read_text().splitlines()[0].split(",")
    assert {"GAUGES.ch_a_uV", "GAUGES.ch_b_uV"} <= set(header)
    imported = tmp_path / "drop.mcap"
    assert main(["import", str(blf), "-o", str(imported), "--rig", str(rig), "-q"]) == 0
    facts = TestFacts(experiment="mass-release-2")
    direct = load_measured(foreign / "drop.mcap", rig=load_rig(rig), facts=facts)
    via_log = load_measured(imported, rig=load_rig(rig), facts=facts)
    assert abs(via_log.release_t_ns - direct.release_t_ns) <= 2000  # the BLF's µs, twice
    for msg, block in direct.blocks.items():
        for sig, v in block.values.items():
            np.testing.assert_array_equal(via_log.blocks[msg].values[sig], v)
