"""twin.analysis.rigfile and testsheet: the rig description, its validation, the canonical
layout, test sheets, and the release of a recording without any release mark."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from daq.schema import DEFAULT_DBC
from rigtwin.cli import main
from twin.analysis.measured import (
    SignalBlock,
    coarse_release_ns,
    load_measured,
    refine_release,
)
from twin.analysis.retime import retime_ns
from twin.analysis.rigfile import MEASUREMENTS, load_rig, shipped_rig
from twin.analysis.testsheet import TestFacts, load_sheet
from twin.errors import MeasurementError, ParameterError

RECORDINGS = Path(__file__).resolve().parents[3] / "recordings"

DBC = """VERSION ""

NS_ :

BS_:

BU_: AMP

BO_ 100 G1: 4 AMP
 SG_ a : 0|16@1- (1,0) [-32768|32767] "uV" AMP
 SG_ b : 16|16@1- (1,0) [-32768|32767] "uV" AMP

BO_ 101 G2: 2 AMP
 SG_ c : 0|16@1- (1,0) [-32768|32767] "uV" AMP

BO_ 102 ST: 2 AMP
 SG_ kg : 0|16@1+ (0.1,0) [0|6553.5] "kg" AMP
"""

GOOD = """dbc = "amps.dbc"
[signals]
axle_left = { signal = "G1.a", factor = 0.001 }
axle_right = "G1.b"
output_shaft = { signal = "G2.c", factor = 2.0 }
mass_left = "ST.kg"
"""


@pytest.fixture()
def rigdir(tmp_path: Path) -> Path:
    (tmp_path / "amps.dbc").write_text(DBC)
    (tmp_path / "rig.toml").write_text(GOOD)
    return tmp_path


def test_shipped_rig_maps_the_shipped_dbc_onto_itself() -> None:
    rig = shipped_rig()
    assert rig.dbc_path == DEFAULT_DBC and rig.is_canonical
    assert set(rig.signals) == set(MEASUREMENTS) and not rig.gauges
    blocks = {"STRAIN": SignalBlock("STRAIN", np.arange(3), {"x": np.ones(3)})}
    assert rig.canonical_blocks(blocks)["STRAIN"] is blocks["STRAIN"]


def test_loading_with_the_shipped_rig_is_the_default() -> None:
    path = RECORDINGS / "mass-release-1.mcap"
    a, b = load_measured(path), load_measured(path, rig=shipped_rig())
    assert a.release_t_ns == b.release_t_ns and a.masses_kg == b.masses_kg
    for name, blk in a.blocks.items():
        for sig, v in blk.values.items():
            np.testing.assert_array_equal(v, b.blocks[name].values[sig])
    assert a.provenance["mass_left_kg"] == "RIG_STATUS"
    assert a.provenance["experiment"] == "metadata"


def test_canonical_blocks_scale_interpolate_and_hold(rigdir: Path) -> None:
    rig = load_rig(rigdir / "rig.toml")
    assert rig.dbc_path == rigdir / "amps.dbc" and not rig.is_canonical
    t = np.array([0, 10, 20, 30], dtype=np.int64)
    blocks = {
        "G1": SignalBlock("G1", t, {"a": np.array([1000.0, 2000, 3000, 4000]),
                                    "b": np.array([1.0, 2, 3, 4])}),
        "G2": SignalBlock("G2", t + 5, {"c": np.array([0.0, 10, 20, 30])}),
        "ST": SignalBlock("ST", np.array([12], dtype=np.int64), {"kg": np.array([20.0])}),
        "OTHER": SignalBlock("OTHER", t, {"z": np.zeros(4)}),
    }
    out = rig.canonical_blocks(blocks)
    s = out["STRAIN"]
    np.testing.assert_array_equal(s.t_ns, t)
    np.testing.assert_allclose(s.values["axle_left_mV"], [1, 2, 3, 4])
    np.testing.assert_allclose(s.values["axle_right_mV"], [1, 2, 3, 4])
    # G2 sampled 5 ns later on a ramp of 1/ns: at t it read 2 * (t - 5); none before its first
    np.testing.assert_allclose(s.values["output_shaft_mV"], [np.nan, 10, 30, 50])
    st = out["RIG_STATUS"]  # a level: held from its sample on, not interpolated
    assert st.t_ns.tolist() == [12] and st.values["mass_left_kg"].tolist() == [20.0]
    assert "OTHER" in out and "G1" not in out


@pytest.mark.parametrize(("text", "match"), [
    ("[signals]\naxle_left = 'G1.a'", r"rig\.toml: dbc: missing"),
    (GOOD.replace("amps.dbc", "nothere.dbc"), r"rig\.toml: dbc: .*nothere\.dbc"),
    (GOOD.replace('"G1.b"', '"G9.b"'), r"signals\.axle_right: message 'G9' is not in"),
    (GOOD.replace('"G1.b"', '"G1.q"'), r"signals\.axle_right: .*no signal 'q' \(has: a, b\)"),
    (GOOD.replace('"G1.b"', '"G1b"'), r"signals\.axle_right: 'G1b' is not MESSAGE\.signal"),
    (GOOD.replace("axle_right", "axle_middle"), r"signals\.axle_middle: unknown measurement"),
    (GOOD.replace('axle_right = "G1.b"\n', ""), r"signals: missing axle_right"),
    (GOOD.replace("factor = 2.0", "factor = 0"), r"signals\.output_shaft\.factor: must not"),
    (GOOD.replace("factor = 2.0", "factor = 'x'"), r"signals\.output_shaft\.factor: expected"),
    (GOOD + "[gauges.axle_left]\ngain_mv_per_rad = 1000.0\nsource = 'guess'\n",
     r"gauges\.axle_left\.source: expected one of shunt, dead-weight"),
    (GOOD + "[gauges.axle_left]\nsource = 'shunt'\n", r"gauges\.axle_left\.gain_mv_per_rad"),
    (GOOD + "[sample_rate_hz]\nG7 = 100.0\n", r"sample_rate_hz\.G7: no such message"),
    (GOOD + "[sample_rate_hz]\nG1 = -1.0\n", r"sample_rate_hz\.G1: must be in"),
    ("colour = 'red'\n" + GOOD, r"unknown key\(s\) colour"),
    ("dbc = [", r"rig\.toml: not valid TOML"),
])
def test_bad_rig_files_name_the_file_and_key(rigdir: Path, text: str, match: str) -> None:
    (rigdir / "rig.toml").write_text(text)
    with pytest.raises(ParameterError, match=match):
        load_rig(rigdir / "rig.toml")


def test_rig_file_gauges_are_read(rigdir: Path) -> None:
    (rigdir / "rig.toml").write_text(GOOD + "[gauges.output_shaft]\ngain_mv_per_rad = -4870\n"
                                     "source = 'dead-weight'\n")
    g = load_rig(rigdir / "rig.toml").gauges["output_shaft"]
    assert (g.gain_mv_per_rad, g.offset_mv, g.source) == (-4870.0, None, "dead-weight")


def test_sheet_row_by_recording_name(tmp_path: Path) -> None:
    sheet = tmp_path / "tests.csv"
    sheet.write_text("file,test_id,mass_kg,mass_right_kg,arm_length_m,experiment\n"
                     "a.mcap,7,20,,0.6,mass-release-2\n"
                     "b.mcap,8,5,6,,\n")
    a = load_sheet(sheet, tmp_path / "a.mcap")
    assert (a.test_id, a.mass_left_kg, a.mass_right_kg, a.arm_length_m, a.experiment) == \
        ("7", 20.0, 20.0, 0.6, "mass-release-2")
    assert a.source == "test sheet tests.csv line 2"
    b = load_sheet(sheet, "elsewhere/b.mcap")
    assert (b.mass_left_kg, b.mass_right_kg, b.arm_length_m, b.experiment) == (5, 6, None, None)
    # the command line fills in over the sheet
    m = TestFacts(mass_left_kg=1.0).merged(b)
    assert (m.mass_left_kg, m.mass_right_kg) == (1.0, 6.0)
    assert m.source == "command line and test sheet tests.csv line 3"
    assert m.source_of("mass_left_kg") == "command line"
    assert m.source_of("mass_right_kg") == "test sheet tests.csv line 3"


@pytest.mark.parametrize(("text", "match"), [
    ("name,mass_kg\na.mcap,1\n", r"tests\.csv: test sheet needs .* 'file' column"),
    ("file,mass_kg\nb.mcap,1\n", r"tests\.csv: no row for a\.mcap"),
    ("file,mass_kg\na.mcap,1\na.mcap,2\n", r"rows 2, 3 all name a\.mcap"),
    ("file,mass_kg\na.mcap,heavy\n", r"tests\.csv line 2: mass_kg: expected a number"),
    ("file,arm_length_m\na.mcap,0\n", r"line 2: arm_length_m: must be positive"),
    ("file,colour\na.mcap,red\n", r"unknown column\(s\) colour"),
])
def test_bad_sheets_name_the_file_line_and_column(tmp_path: Path, text: str,
                                                  match: str) -> None:
    (tmp_path / "tests.csv").write_text(text)
    with pytest.raises(ParameterError, match=match):
        load_sheet(tmp_path / "tests.csv", "a.mcap")


def _released_strain(t0_ns: int, noise: float, seed: int) -> SignalBlock:
    """2 kHz strain held at 10 mV, released at ``t0_ns`` into a 5 Hz cosine decay to 2 mV."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, 2_000_000_000, 500_000, dtype=np.int64) + 137
    ts = (t - t0_ns) * 1e-9
    v = np.where(ts < 0, 10.0, 2.0 + 8.0 * np.cos(2 * math.pi * 5.0 * np.clip(ts, 0, None)))
    v = v + noise * rng.standard_normal(t.size)
    vals = {n: v.copy() for n in ("axle_left_mV", "axle_right_mV", "output_shaft_mV")}
    return SignalBlock("STRAIN", t, vals)


@pytest.mark.parametrize("seed", [1, 2])
def test_release_from_the_strain_step_without_any_mark(seed: int) -> None:
    t0 = 1_000_123_456
    blk = _released_strain(t0, 0.002, seed)
    raw = coarse_release_ns(Path("x.mcap"), {}, {"STRAIN": blk})
    # seen after the release, within the 25 ms refine_release searches before it
    assert t0 <= raw <= t0 + 20_000_000
    ns, method, _ = refine_release({"STRAIN": blk}, raw, raw_label="coarse search")
    assert method == "strain departure"
    assert abs(ns - t0) <= 500_000  # one sample


def test_no_mark_and_no_step_is_an_error() -> None:
    t = np.arange(0, 1_000_000_000, 500_000, dtype=np.int64)
    flat = SignalBlock("STRAIN", t, {"axle_left_mV": np.zeros(t.size)})
    with pytest.raises(MeasurementError, match=r"x\.mcap: no release found"):
        coarse_release_ns(Path("x.mcap"), {}, {"STRAIN": flat})


def test_replay_refuses_three_masses(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", "x.mcap", "--mass-kg", "1", "2", "3"]) == 2
    assert "--mass-kg takes one value" in capsys.readouterr().err


@pytest.mark.parametrize("ppm", [0.0, 120.0, -150.0])
def test_retime_recovers_sample_times_losses_and_a_stall(ppm: float) -> None:
    """Receive times = sample times + a latency >= 20 µs (exponential jitter), a node clock
    ``ppm`` off nominal, three samples lost and a 3 ms stall delivering ten frames at once:
    the numbering must be exact and the times the true ones plus the (unobservable) constant
    part of the latency, to the spread of the least-delayed frames."""
    rng = np.random.default_rng(11)
    n, period = 8000, 500_000.0 * (1 + ppm * 1e-6)
    idx = np.arange(n)
    t_true = (1_700_000_000_000_000_000 + np.round(idx * period)).astype(np.int64)
    rx = t_true + 20_000 + rng.exponential(60_000, n).astype(np.int64)
    rx[3000:3010] = t_true[3010] + 3_000_000
    rx = np.maximum.accumulate(rx)
    keep = np.ones(n, dtype=bool)
    keep[[1000, 1001, 5000]] = False
    r = retime_ns(rx[keep], 2000.0)
    np.testing.assert_array_equal(r.index, idx[keep])
    assert r.missing == 3
    err = r.t_ns - t_true[keep]
    assert err.min() >= 0 and err.max() <= 20_000 + 10_000  # constant 20 µs, spread < 10 µs
    assert r.period_ns == pytest.approx(period, rel=5e-6)
