"""``rigtwin replay`` of one recording holding several tests (a day of continuous logging).

Three emulated tests (different experiments, masses and test ids) are joined into one
continuous frame stream (counters and sample times carried on across the joins, as a rig
logging all day would send them) and written through the Recorder. Each release must be found,
analysed in its own window and summarised with its own masses.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import cantools
import pytest

from daq.recorder import Recorder
from daq.schema import DEFAULT_DBC
from emulator.config import EmulatorConfig
from emulator.rig import RigEmulator
from rigtwin.cli import main
from twin.analysis.measured import find_tests, load_measured
from twin.experiments.definitions import RIG_TESTS

T0_NS = 1_800_000_000_000_000_000
PRE_S, POST_S = 2.0, 2.0  # each emulated test: release at PRE_S into its LEN_S
LEN_S = PRE_S + POST_S
TESTS = (("mass-release-1", 11), ("mass-release-2", 12), ("mass-release-1", 13))
RATES = {"STRAIN": 2000.0, "ACCEL": 2000.0, "RIG_STATUS": 50.0}


def _release_ns(k: int) -> int:
    return T0_NS + round((k * LEN_S + PRE_S) * 1e9)


@pytest.fixture(scope="module")
def frames() -> list[can.Message]:
    db = cantools.database.load_file(str(DEFAULT_DBC))
    assert isinstance(db, cantools.database.can.Database)
    counters: dict[int, int] = {}
    out: list[can.Message] = []
    for k, (name, test_id) in enumerate(TESTS):
        em = RigEmulator(None, EmulatorConfig(name, seed=k, pre_s=PRE_S, post_s=POST_S,
                                              test_id=test_id))
        for f in em.schedule:
            if f.t_s >= POST_S:  # the next test's first frame takes this instant
                continue
            msg = db.get_message_by_frame_id(f.arbitration_id)
            v = dict(msg.decode(f.data, decode_choices=False))
            n = counters.get(f.arbitration_id, int(v["counter"]))  # type: ignore[arg-type]
            v["counter"] = n % 256
            counters[f.arbitration_id] = n + 1
            t_ns = T0_NS + round((k * LEN_S + PRE_S + f.t_s) * 1e9)
            out.append(can.Message(timestamp=t_ns / 1e9, arbitration_id=f.arbitration_id,
                                   data=msg.encode(v), is_extended_id=False, channel="can0"))
    return out


def _record(path: Path, frames: list[can.Message]) -> Path:
    with Recorder(path, fsync=False, sample_rates_hz=RATES) as rec:
        for m in frames:
            rec.on_frame(m)
    return path


@pytest.fixture(scope="module")
def day(tmp_path_factory: pytest.TempPathFactory, frames: list[can.Message]) -> Path:
    return _record(tmp_path_factory.mktemp("multitest") / "day.mcap", frames)


def test_every_release_is_one_test_with_its_own_window(day: Path) -> None:
    tests = find_tests(day)
    assert [t.index for t in tests] == [1, 2, 3]
    status_period_ns = round(1e9 / RATES["RIG_STATUS"])
    for k, t in enumerate(tests):
        # the recorder marks the first status frame reporting the magnets released
        assert 0 <= t.release_ns - _release_ns(k) <= status_period_ns
    # windows meet half-way between releases, never reaching a neighbour's release
    assert tests[0].post_s == pytest.approx(tests[1].pre_s) == pytest.approx(LEN_S / 2, abs=0.03)
    assert tests[0].pre_s == 10.0 and tests[-1].post_s == 10.0
    m = load_measured(day, release_ns=tests[1].release_ns, pre_s=tests[1].pre_s,
                      post_s=tests[1].post_s)
    t = m.block("STRAIN").t_ns
    assert t[0] >= tests[1].release_ns - tests[1].pre_s * 1e9 > _release_ns(0)
    assert t[-1] < tests[1].release_ns + tests[1].post_s * 1e9 < _release_ns(2)


def test_replay_writes_one_summary_per_test_and_a_series_table(
        day: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(day), "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for k, (name, test_id) in enumerate(TESTS):
        s = json.loads((tmp_path / f"day.{k + 1:03d}.summary.json").read_text())
        assert s["test_index"] == k + 1 and s["test_id"] == str(test_id)
        assert s["experiment"] == name
        plan = RIG_TESTS[name]
        assert s["setup"]["masses_kg"] == pytest.approx([plan.mass_left_kg, plan.mass_right_kg])
        # the refined release lies within its stated uncertainty of the emulated one (plus the
        # 0.5 ms sample period the estimate is quantised to)
        rel = s["setup"]["release"]
        err_ms = (s["release_t_ns"] - _release_ns(k)) / 1e6
        assert abs(err_ms) <= rel["uncertainty_ms"] + 0.5
    rows = [line.split() for line in out.splitlines()
            if line.split()[:1] in ([str(i)] for _n, i in TESTS)]
    assert [(r[0], r[1]) for r in rows[-3:]] == [(str(i), n) for n, i in TESTS]
    assert "f1: first mode" in out


def test_output_paths_and_write_sim_need_a_single_test(day: Path, tmp_path: Path) -> None:
    assert main(["replay", str(day), "--summary", str(tmp_path / "s.json"), "-q"]) == 2
    assert main(["replay", str(day), "--write-sim", "--out-dir", str(tmp_path), "-q"]) == 2
    assert not list(tmp_path.iterdir())


def test_without_status_every_knock_is_one_test(
        tmp_path: Path, frames: list[can.Message]) -> None:
    """A rig without a status message: no release events, no magnet edges; each test is
    found from its bar-accelerometer knock, close enough for the refinement's search window
    (25 ms before to 20 ms after the estimate, twin.analysis.release)."""
    status_id = cantools.database.load_file(str(DEFAULT_DBC)).get_message_by_name(
        "RIG_STATUS").frame_id  # type: ignore[union-attr]
    rec = _record(tmp_path / "nostatus.mcap",
                  [m for m in frames if m.arbitration_id != status_id])
    tests = find_tests(rec)
    assert len(tests) == len(TESTS)
    for k, t in enumerate(tests):
        assert -20e6 <= t.release_ns - _release_ns(k) <= 25e6
