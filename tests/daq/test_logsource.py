"""CAN logs in: every format python-can writes is imported back to the frames python-can's own
reader sees; logs of one shipped test read the same whatever the format; filters as python-can
filters; metadata and errors name the file."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest

from daq import mcapio
from daq.canfilter import parse_filters
from daq.errors import ConfigError, RecordingError
from daq.export import EXPORT_FORMATS, export, frame_to_message
from daq.logimport import import_log
from daq.logsource import LOG_FORMATS, SOURCE_METADATA, LogSource
from daq.readers import open_source
from daq.recorder import Recorder
from daq.schema import TEST_METADATA
from rigtwin.commands import importlog as import_cmd
from rigtwin.commands import info as info_cmd
from twin.analysis.measured import load_measured

MakeFrame = Callable[..., can.Message]
REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "recordings" / "mass-release-1.mcap"
#: every frame format python-can writes (MF4 only with asammdf, which the dev env lacks)
FRAME_FORMATS = sorted(n for n, f in EXPORT_FORMATS.items() if f.factory is not None)


@pytest.fixture(scope="module")
def small(make_frame: MakeFrame, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recording with standard, extended, remote and error frames; times with sub-µs parts."""
    path = tmp_path_factory.mktemp("logsrc") / "small.mcap"
    with Recorder(path, channel="vcan0", fsync=False) as rec:
        for i in range(200):
            t = 1_700_000_000.0 + i * 0.0005 + 3.7e-7
            rec.on_frame(make_frame("STRAIN", t, i, axle_right_mV=i * 0.01))
            rec.on_frame(make_frame("ACCEL", t + 0.0001, i))
        rec.on_frame(can.Message(timestamp=1_700_000_001.0, arbitration_id=0x1234567,
                                 is_extended_id=True, data=b"\xde\xad", channel="vcan0"))
        rec.on_frame(can.Message(timestamp=1_700_000_001.1, arbitration_id=0x321,
                                 is_extended_id=False, is_remote_frame=True, dlc=4,
                                 channel="vcan0"))
        rec.on_frame(can.Message(timestamp=1_700_000_001.2, arbitration_id=0x0,
                                 is_extended_id=False, is_error_frame=True, channel="vcan0"))
    return path


def _key(m: can.Message) -> tuple[int, bytes, bool, bool, bool]:
    return (m.arbitration_id, bytes(m.data), bool(m.is_extended_id), bool(m.is_remote_frame),
            bool(m.is_error_frame))


@pytest.mark.parametrize("fmt", FRAME_FORMATS)
def test_export_then_import_gives_python_cans_frames(small: Path, tmp_path: Path,
                                                     fmt: str) -> None:
    log, _n = export(small, fmt, tmp_path / f"x{EXPORT_FORMATS[fmt].suffix}")
    spec = LOG_FORMATS[EXPORT_FORMATS[fmt].suffix]
    reference = list(can.LogReader(log, **dict(spec.reader_kwargs or {})))  # python-can's view
    out = tmp_path / "back.mcap"
    res = import_log(log, out)
    back = list(mcapio.iter_raw(out))
    assert len(back) == len(reference) == res.summary.frames
    assert [_key(frame_to_message(f)) for f in back] == [_key(m) for m in reference]
    # times: python-can's float seconds rounded to the format's 1 µs, exactly
    assert [f.t_ns for f in back] == [round(m.timestamp * 1e6) * 1000 for m in reference]
    # and against the original: same frames (TRC: python-can writes no remote/error frames)
    orig = list(mcapio.iter_raw(small))
    if fmt == "trc":
        orig = [f for f in orig if not (f.is_remote_frame or f.is_error_frame)]
    # (an error frame's id format means nothing: readers make it extended, python-can's default)
    assert [(f.arbitration_id, f.data, f.is_error_frame or f.is_extended_id, f.is_remote_frame)
            for f in back] == [(f.arbitration_id, f.data, f.is_error_frame or f.is_extended_id,
                                f.is_remote_frame) for f in orig]
    rel = np.array([f.t_ns - back[0].t_ns for f in back]) - \
        np.array([f.t_ns - orig[0].t_ns for f in orig])
    # each end: rounded to 1 µs (0.5 µs) of a float with 0.24 µs resolution at this epoch
    assert np.abs(rel).max() <= 2 * (500 + 240)
    # ASC keeps the start only to the ms it writes in its header; the others to the µs
    start_err = abs(back[0].t_ns - orig[0].t_ns)
    assert start_err < (1_000_000 if fmt == "asc" else 500 + 240)
    # samples decoded and counted as in a live recording of the same frames
    strain = [s for s in mcapio.iter_samples(out, ["STRAIN"])]
    assert [s.values["axle_right_mV"] for s in strain] == \
        pytest.approx([i * 0.01 for i in range(200)], abs=1e-3)
    assert res.summary.dropped_total == 0
    meta = mcapio.read_test_metadata(out)
    assert meta["source_file"] == log.name and meta["source_format"] == spec.name
    assert meta["source_sha256"] == hashlib.sha256(log.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def shipped_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The shipped mass-release test written by python-can's BLF, ASC and candump writers."""
    d = tmp_path_factory.mktemp("shipped")
    with open_source(SHIPPED) as src:
        frames = list(src.frames())
    out = {}
    for name, writer, suffix in (("blf", can.BLFWriter, ".blf"), ("asc", can.ASCWriter, ".asc"),
                                 ("candump", can.CanutilsLogWriter, ".log")):
        path = d / f"test{suffix}"
        w = writer(path)
        for f in frames:
            w.on_message_received(frame_to_message(f))
        w.stop()
        out[name] = path
    return out


def test_one_test_reads_the_same_from_blf_asc_and_candump(shipped_logs: dict[str, Path]) -> None:
    ref = load_measured(SHIPPED)
    for name, path in shipped_logs.items():
        m = load_measured(path)
        assert m.experiment == ref.experiment and m.masses_kg == ref.masses_kg, name
        assert m.arm_length_m == ref.arm_length_m and m.test_id == ref.test_id
        # the logs hold µs (ASC: start to the ms): the release and every sample time move
        # together by that shift at most, the values are identical
        shift = m.release_t_ns - ref.release_t_ns
        assert abs(shift) < (1_000_000 if name == "asc" else 1000), name
        for msg, block in ref.blocks.items():
            got = m.blocks[msg]
            # each time and the release rounded to the µs: two roundings of <= 1 µs each
            np.testing.assert_allclose(got.t_ns - ref.blocks[msg].t_ns, shift, atol=2000)
            for sig, v in block.values.items():
                np.testing.assert_array_equal(got.values[sig], v)


def test_info_on_a_log_counts_what_python_can_reads(shipped_logs: dict[str, Path],
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    log = shipped_logs["candump"]
    assert info_cmd.main([str(log), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    ref = list(can.LogReader(log))
    assert info["frames"] == len(ref) == info["channels"]["/can/raw"]
    assert info["start_ns"] == round(ref[0].timestamp * 1e6) * 1000
    assert info["end_ns"] == round(ref[-1].timestamp * 1e6) * 1000  # from the file's tail
    assert info["metadata"][SOURCE_METADATA]["source_sha256"] == \
        hashlib.sha256(log.read_bytes()).hexdigest()
    assert info["event_counts"].get("release") == 2  # magnets of RIG_STATUS, as recorded
    assert info["dropped_total"] == 0


def test_filters_match_python_cans_own_filtering(small: Path, tmp_path: Path) -> None:
    text = "110:7F0,1234567:1FFFFFFF"
    flt = parse_filters(text)
    # reference: python-can's software filter on a real (virtual) bus
    with can.Bus(interface="virtual", channel=f"flt-{tmp_path.name}") as bus:
        bus.set_filters(flt.python_can())
        frames = list(mcapio.iter_raw(small))
        want = [f for f in frames if bus._matches_filters(frame_to_message(f))]
    log, _ = export(small, "candump", tmp_path / "x.log")
    assert import_cmd.main([str(log), "-o", str(tmp_path / "f.mcap"), "--filter", text,
                            "-q"]) == 0
    got = list(mcapio.iter_raw(tmp_path / "f.mcap"))
    assert [(f.arbitration_id, f.data) for f in got] == [(f.arbitration_id, f.data) for f in want]
    assert 0 < len(got) < len(frames)
    inv = parse_filters("110~7FF")  # everything but 0x110
    assert [inv.matches(i) for i in (0x110, 0x111, 0x120)] == [False, True, True]
    for bad in ("110", "110:xyz", "1:2:3", "20000000:1"):
        with pytest.raises(ConfigError, match="--filter"):
            parse_filters(bad)


def test_import_cli_several_logs_never_overwrites(small: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    a, _ = export(small, "blf", tmp_path / "a.blf")
    b, _ = export(small, "asc", tmp_path / "b.asc")
    outdir = tmp_path / "out"
    outdir.mkdir()
    assert import_cmd.main([str(a), str(b), "--out-dir", str(outdir), "-q",
                            "--channel-map", "0=rig"]) == 0
    assert "imported 403 frames" in capsys.readouterr().out
    assert {f.channel for f in mcapio.iter_raw(outdir / "a.mcap")} == {"rig"}
    before = (outdir / "b.mcap").read_bytes()
    assert import_cmd.main([str(a), str(b), "--out-dir", str(outdir), "-q"]) == 1
    assert "exists" in capsys.readouterr().err
    assert (outdir / "b.mcap").read_bytes() == before
    with pytest.raises(SystemExit):
        import_cmd.main([str(a), str(b), "-o", str(tmp_path / "one.mcap")])


def test_foreign_and_broken_logs_are_named(tmp_path: Path) -> None:
    odd = tmp_path / "trace.xyz"
    odd.write_text("hello")
    with pytest.raises(RecordingError, match=r"trace\.xyz: unknown recording format.*\.blf"):
        open_source(odd)
    with pytest.raises(RecordingError, match="no such recording"):
        open_source(tmp_path / "missing.blf")
    bad = tmp_path / "bad.log"
    bad.write_text("(1700000000.000000) can0 123#0011\n(17000x) can0 12G#zz\n")
    with LogSource(bad) as src:
        frames = src.frames()
        assert next(frames).arbitration_id == 0x123
        with pytest.raises(RecordingError, match=r"bad\.log: cannot read candump log after "
                                                 r"frame 1"):
            next(frames)


def test_mf4_logs_need_asammdf() -> None:
    pytest.importorskip("asammdf", reason="asammdf (python-can[mf4]) is not installed; "
                        "python-can then imports it on every 'import can'")
    assert "mf4" in EXPORT_FORMATS


def test_time_range_of_a_filtered_log_reads_the_file(small: Path, tmp_path: Path) -> None:
    log, _ = export(small, "candump", tmp_path / "x.log")
    with LogSource(log, filters=parse_filters("120:7FF")) as src:
        t = [f.t_ns for f in src.frames()]
        assert src.time_range_ns() == (t[0], t[-1])
        assert src.metadata()[TEST_METADATA]["dbc_file"] == "rig.dbc"


def test_play_a_log_through_a_filter(small: Path, tmp_path: Path, vchannel: str) -> None:
    from daq.play import PlayConfig, Player

    log, _ = export(small, "blf", tmp_path / "x.blf")
    flt = parse_filters("120:7FF")
    want = [bytes(m.data) for m in can.LogReader(log) if m.arbitration_id == 0x120]
    with can.Bus(interface="virtual", channel=vchannel) as tx, \
            can.Bus(interface="virtual", channel=vchannel) as rx:
        report = Player(log, tx, PlayConfig(rate=20.0, can_filter=flt)).run()
        got = []
        while (m := rx.recv(0.0)) is not None:
            got.append(m)
    assert report.frames_sent == len(want) == 200
    assert [bytes(m.data) for m in got] == want and {m.arbitration_id for m in got} == {0x120}


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_signal_table_holds_what_cantools_decodes(small: Path, tmp_path: Path, db: object,
                                                  suffix: str) -> None:
    from rigtwin.commands import export as export_cmd

    out = tmp_path / f"sig{suffix}"
    assert export_cmd.main([str(small), "-o", str(out), "--signals", "-q",
                            "--message", "STRAIN"]) == 0
    frames = [f for f in mcapio.iter_raw(small) if f.arbitration_id == 0x110]
    ref = [db.decode_message(0x110, f.data) for f in frames]  # type: ignore[attr-defined]
    if suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(out)
        col = table.column("STRAIN.axle_right_mV").to_pylist()
        assert table.schema.field("STRAIN.axle_right_mV").metadata == {b"unit": b"mV"}
        t_ns = table.column("t_ns").to_pylist()
    else:
        import csv

        with open(out, newline="") as fh:
            rows = list(csv.DictReader(fh))
        col = [float(r["STRAIN.axle_right_mV"]) for r in rows]
        t_ns = [int(r["t_ns"]) for r in rows]
    assert col == [r["axle_right_mV"] for r in ref]
    assert t_ns == sorted(t_ns) and len(t_ns) == 200


def test_reading_a_log_holds_a_bounded_part_of_it(tmp_path: Path, make_frame: MakeFrame) -> None:
    import tracemalloc

    def write(n: int) -> Path:
        path = tmp_path / f"{n}.log"
        w = can.CanutilsLogWriter(path, channel="can0")
        for i in range(n):
            w.on_message_received(make_frame("STRAIN", 1_700_000_000.0 + i * 5e-4, i))
        w.stop()
        return path

    def peak(path: Path) -> int:
        with LogSource(path) as src:
            tracemalloc.start()
            for _s in src.samples():
                pass
            _cur, top = tracemalloc.get_traced_memory()
            tracemalloc.stop()
        return top

    short, long = write(1_500), write(6_000)  # 0.75 s and 3 s of 2 kHz samples
    # the reorder heap holds REORDER_HORIZON_NS (1 s) of samples whatever the length: a log
    # four times longer may not need much more (a full load would need four times as much)
    assert peak(long) < 2 * peak(short)


def test_a_gzipped_log_is_read_like_the_plain_one(small: Path, tmp_path: Path) -> None:
    import gzip

    log, _ = export(small, "asc", tmp_path / "x.asc")
    gz = tmp_path / "x.asc.gz"
    gz.write_bytes(gzip.compress(log.read_bytes()))
    with LogSource(log) as plain, open_source(gz) as packed:
        assert list(packed.frames()) == list(plain.frames())
        assert packed.time_range_ns() == plain.time_range_ns()


def test_a_log_broken_part_way_leaves_no_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.log"
    bad.write_text("(1700000000.000000) can0 123#0011\n(17000x) can0 12G#zz\n")
    out = tmp_path / "bad.mcap"
    assert import_cmd.main([str(bad), "-o", str(out), "-q"]) == 1
    assert not out.exists()
    with pytest.raises(ConfigError, match="already an MCAP"):
        import_log(SHIPPED, tmp_path / "x.mcap")


FOREIGN_DBC = """VERSION ""

NS_ :

BS_:

BU_: AMP

BO_ 768 AMP_FORCE: 4 AMP
 SG_ force_N : 0|16@1- (0.1,0) [-3276.8|3276.7] "N" Vector__XXX
 SG_ temp_C : 16|8@1+ (0.5,-20) [-20|107.5] "degC" Vector__XXX

"""


def test_import_with_your_own_dbc(tmp_path: Path) -> None:
    import cantools

    dbc = tmp_path / "amps.dbc"
    dbc.write_text(FOREIGN_DBC)
    db = cantools.database.load_file(str(dbc))
    msg = db.get_message_by_name("AMP_FORCE")
    log = tmp_path / "amps.log"
    w = can.CanutilsLogWriter(log, channel="can1")
    values = [(-100.0 + 3.3 * i, 20.0 + 0.5 * (i % 40)) for i in range(300)]
    for i, (f, t) in enumerate(values):
        w.on_message_received(can.Message(
            timestamp=1_700_000_000.0 + i * 0.01, arbitration_id=0x300, is_extended_id=False,
            data=msg.encode({"force_N": f, "temp_C": t})))
    w.stop()
    out = tmp_path / "amps.mcap"
    assert import_cmd.main([str(log), "-o", str(out), "--dbc", str(dbc), "-q"]) == 0
    got = list(mcapio.iter_samples(out, ["AMP_FORCE"]))
    ref = [db.decode_message(0x300, m.data) for m in can.LogReader(log)]
    assert [s.values["force_N"] for s in got] == [r["force_N"] for r in ref]
    assert [s.values["temp_C"] for s in got] == [r["temp_C"] for r in ref]
    assert got[0].counter is None  # no counter signal: no counter checks, nothing dropped
    assert mcapio.read_test_metadata(out)["dbc_file"] == "amps.dbc"
    assert mcapio.read_attachments(out)["rig.dbc"].decode() == FOREIGN_DBC
