"""Recorder: virtual-bus recording, MCAP layout and schemas, faults, triggers, chunk timing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from daq import mcapinfo, mcapio
from daq.codec import DecodedSample
from daq.errors import ConfigError, RecordingError
from daq.recorder import Recorder, TestMetadata, raw_frame_json, record_bus
from daq.schema import DEFAULT_DBC, RAW_TOPIC, SUMMARY_METADATA, TEST_METADATA, RawFrame
from daq.trigger import TriggerConfig

MakeFrame = Callable[..., can.Message]
_STRAIN_ID = cantools.database.load_file(str(DEFAULT_DBC)).get_message_by_name("STRAIN").frame_id
REPO = Path(__file__).resolve().parents[2]
HELPER = Path(__file__).with_name("feed_and_record.py")


def _check_json_schema(value: Any, schema: dict[str, Any], where: str) -> None:
    """The subset of JSON Schema our schemas use: type, properties, required, items, enum."""
    kinds = {"object": dict, "array": list, "string": str, "boolean": bool}
    t = schema.get("type")
    if t == "integer":
        assert isinstance(value, int) and not isinstance(value, bool), where
    elif t == "number":
        assert isinstance(value, int | float) and not isinstance(value, bool), where
    elif t is not None:
        assert isinstance(value, kinds[t]), f"{where}: {value!r} is not {t}"
    if "enum" in schema:
        assert value in schema["enum"], where
    if t == "object":
        for name in schema.get("required", []):
            assert name in value, f"{where}: missing {name}"
        for name, sub in schema.get("properties", {}).items():
            if name in value:
                _check_json_schema(value[name], sub, f"{where}.{name}")
    if t == "array" and "items" in schema:
        for k, item in enumerate(value):
            _check_json_schema(item, schema["items"], f"{where}[{k}]")


def test_raw_json_matches_the_contract_encoder() -> None:
    frames = [
        can.Message(timestamp=1.5, arbitration_id=0x110, data=bytes(range(8)),
                    is_extended_id=False, channel="vcan0"),
        can.Message(timestamp=2.0, arbitration_id=0x1ABCDEF0, data=b"\xff",
                    is_extended_id=True, is_rx=False),
        can.Message(timestamp=3.0, arbitration_id=0x123, data=bytes(range(12)), is_fd=True,
                    bitrate_switch=True, error_state_indicator=True, is_extended_id=False),
        can.Message(timestamp=4.0, arbitration_id=0x7FF, is_remote_frame=True, dlc=4,
                    is_extended_id=False),
        can.Message(timestamp=5.0, arbitration_id=0x4, is_error_frame=True, data=b"\x00" * 8,
                    is_extended_id=False),
    ]
    for k, msg in enumerate(frames):
        t_ns = 1_700_000_000_123_456_789 + k
        ours = json.loads(raw_frame_json(msg, t_ns, str(msg.channel or "can1")))
        ref = RawFrame(t_ns=t_ns, arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                       is_extended_id=msg.is_extended_id, channel=str(msg.channel or "can1"),
                       dlc=can.util.len2dlc(len(msg.data)) if msg.is_fd else msg.dlc,
                       is_rx=msg.is_rx, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator,
                       is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame)
        assert ours == json.loads(ref.to_json())
    assert json.loads(raw_frame_json(frames[2], 0, ""))["DLC"] == 9  # 12 bytes -> DLC 9


def _scenario(make_frame: MakeFrame, t0: float) -> list[can.Message]:
    """Rig traffic with faults: drops, an unknown-id burst, a wrong DLC, an error frame."""
    out: list[can.Message] = []
    for i in range(400):
        t = t0 + i * 0.0005
        if i not in (50, 51):  # two STRAIN frames lost
            out.append(make_frame("STRAIN", t, i, axle_left_mV=i * 0.01))
        out.append(make_frame("ACCEL", t + 0.0001, i, bar_left_m_per_s2=(i % 50) * 1.5))
        if i % 40 == 0:
            out.append(make_frame("RIG_STATUS", t + 0.0002, i // 40,
                                  magnet_left=1 if i < 200 else 0))
    for k in range(5):
        out.append(can.Message(timestamp=t0 + 0.3 + k * 1e-5, arbitration_id=0x555 + k,
                               data=b"\x01\x02\x03", is_extended_id=False))
    bad = make_frame("ACCEL", t0 + 0.31, 0)
    out.append(can.Message(timestamp=bad.timestamp, arbitration_id=bad.arbitration_id,
                           data=bytes(bad.data[:5]), is_extended_id=False))
    out.append(can.Message(timestamp=t0 + 0.32, arbitration_id=0x20000004, is_error_frame=True,
                           data=b"\x00\x04\x00\x00\x00\x00\x00\x00", is_extended_id=False))
    return sorted(out, key=lambda m: m.timestamp)


def test_virtual_bus_recording_keeps_every_frame(
    make_frame: MakeFrame, db: cantools.database.can.Database, vchannel: str, tmp_path: Path
) -> None:
    path = tmp_path / "rec.mcap"
    sent = _scenario(make_frame, time.time())
    rx = can.Bus(interface="virtual", channel=vchannel, preserve_timestamps=True)
    tx = can.Bus(interface="virtual", channel=vchannel, preserve_timestamps=True)
    stop = threading.Event()
    recorder = Recorder(path, metadata=TestMetadata(test_id=7, experiment="drop",
                                                    operator="kim", mass_left_kg=10.0,
                                                    mass_right_kg=12.5), channel=vchannel)

    def send_all() -> None:
        for m in sent:
            tx.send(m)
        while recorder.frames < len(sent):
            time.sleep(0.005)
        stop.set()

    th = threading.Thread(target=send_all)
    th.start()
    summary = record_bus(rx, recorder, stop=stop, duration_s=20, handle_signals=False)
    th.join()
    rx.shutdown()
    tx.shutdown()
    assert summary.frames == summary.frames_written == len(sent)
    assert summary.dropped == {"STRAIN": 2, "ACCEL": 0, "RIG_STATUS": 0}
    assert summary.unknown_frames == 5 and summary.bad_length_frames == 1
    assert summary.bus_errors == 1
    assert recorder.close() is summary  # close is safe twice

    raw = list(mcapio.iter_raw(path))
    assert [(f.arbitration_id, f.data, f.t_ns) for f in raw] == [
        (m.arbitration_id, bytes(m.data), round(m.timestamp * 1e9)) for m in sent]
    assert all(f.channel == vchannel for f in raw)
    samples = list(mcapio.iter_samples(path))
    decodable = [m for m in sent if not m.is_error_frame and m.arbitration_id in
                 (0x110, 0x120, 0x300) and len(m.data) == 8]
    assert len(samples) == len(decodable) == summary.decoded
    by_rx = {(s.message, s.rx_t_ns): s for s in samples}
    for m in decodable:
        msg = db.get_message_by_frame_id(m.arbitration_id)
        s = by_rx[(msg.name, round(m.timestamp * 1e9))]
        assert s.values == msg.decode(bytes(m.data), decode_choices=False)
    events = list(mcapio.iter_events(path))
    kinds = [e.kind for e in events]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    assert kinds.count("gap") == 1 and kinds.count("bad_length") == 1
    assert kinds.count("unknown_id") == 5 and kinds.count("bus_error") == 1
    assert kinds.count("release") == 1
    gap = next(e for e in events if e.kind == "gap")
    assert gap.source == "STRAIN" and gap.data["dropped"] == 2
    meta = mcapio.read_metadata(path)
    assert meta[TEST_METADATA]["test_id"] == "7" and meta[TEST_METADATA]["operator"] == "kim"
    assert meta[TEST_METADATA]["mass_right_kg"] == "12.5"
    assert meta[SUMMARY_METADATA]["dropped_total"] == "2"
    assert json.loads(meta[SUMMARY_METADATA]["dropped"])["STRAIN"] == 2
    status = json.loads(meta[SUMMARY_METADATA]["rig_status"])
    assert status["test_id"] == 42 and status["mass_right_kg"] == 12.5
    att = mcapio.read_attachments(path)
    assert att["rig.dbc"].decode().startswith('VERSION "rigtwin rig')
    assert json.loads(att["test-config.json"])["test"]["experiment"] == "drop"


def test_plain_mcap_reader_and_json_schemas(make_frame: MakeFrame, tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    with Recorder(path, format_version=1) as rec:  # the JSON contract of format 1
        for m in _scenario(make_frame, 1_700_000_000.0):
            rec.on_frame(m)
    seen: dict[str, int] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            payload = json.loads(message.data)
            _check_json_schema(payload, json.loads(schema.data), channel.topic)
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic.startswith("/signals/"):
                assert message.log_time == payload["timestamp_ns"]
                assert message.publish_time == payload["rx_timestamp_ns"]
                props = json.loads(schema.data)["properties"]
                assert set(payload) == set(props)  # every DBC signal, nothing else
    assert seen["/signals/STRAIN"] == 398 and seen["/signals/ACCEL"] == 400
    assert seen["/signals/RIG_STATUS"] == 10 and seen[RAW_TOPIC] == 398 + 400 + 10 + 7


def test_rerun_mcap_info_accepts_a_recording(
    make_frame: MakeFrame, tmp_path: Path, rerun_env: dict[str, str]
) -> None:
    rerun = REPO / ".venv" / "bin" / "rerun"
    if not rerun.exists():
        pytest.skip("rerun-sdk CLI not installed in .venv")
    path = tmp_path / "rr.mcap"
    with Recorder(path) as rec:
        for m in _scenario(make_frame, 1_700_000_000.0):
            rec.on_frame(m)
    res = subprocess.run([str(rerun), "mcap", "info", str(path)], capture_output=True,
                         text=True, env=rerun_env, timeout=60)
    assert res.returncode == 0, res.stderr
    for topic in ("/can/raw", "/events", "/signals/STRAIN", "rigtwin.CanDataFrame"):
        assert topic in res.stdout


def _drop_test(make_frame: MakeFrame, t0: float, release_at_s: float, seconds: float,
               *, accel_at_s: float | None = None) -> list[can.Message]:
    """2 kHz accel + 50 Hz status; magnet released at ``release_at_s``."""
    out = []
    n = round(seconds * 2000)
    for i in range(n):
        t = i / 2000
        a = 300.0 if accel_at_s is not None and accel_at_s <= t < accel_at_s + 0.01 else 0.5
        out.append(make_frame("ACCEL", t0 + t, i, bar_right_m_per_s2=a))
        if i % 40 == 0:
            out.append(make_frame("RIG_STATUS", t0 + t + 1e-4, i // 40,
                                  magnet_left=1 if t < release_at_s else 0,
                                  magnet_right=1 if t < release_at_s else 0))
    return out


def test_single_trigger_file_has_pre_and_exact_time(make_frame: MakeFrame,
                                                     tmp_path: Path) -> None:
    t0 = 1_700_000_100.0
    frames = _drop_test(make_frame, t0, release_at_s=3.0, seconds=6.0, accel_at_s=3.0125)
    path = tmp_path / "trig.mcap"
    cfg = TriggerConfig(source="any", pre_s=1.0, post_s=2.0, max_triggers=1)
    with Recorder(path, trigger=cfg) as rec:
        for m in frames:
            rec.on_frame(m)
            if rec.finished:
                break
        assert rec.finished
    summary = rec.close()
    assert summary.paths == (path,)
    # status frames come every 20 ms: the magnet edge is seen at 3.0001 s; the accelerometer
    # crosses at 3.0125 s, so 'any' fires on the magnet frame's sample time
    expected = round((t0 + 3.0 + 1e-4) * 1e9)
    assert summary.trigger_times_ns == (expected,)
    raw = list(mcapio.iter_raw(path))
    pre = (expected - raw[0].t_ns) / 1e9
    post = (raw[-1].t_ns - expected) / 1e9
    assert pre >= 1.0 and pre < 1.1
    assert 2.0 - 0.001 <= post < 2.0 + 0.001
    trig = [e for e in mcapio.iter_events(path) if e.kind == "trigger"]
    assert len(trig) == 1 and trig[0].t_ns == expected and trig[0].data["source"] == "release"
    meta = mcapio.read_summary_metadata(path)
    assert int(meta["trigger_time_ns"]) == expected
    assert float(meta["pre_trigger_s"]) >= 1.0
    # accel source: fires exactly on the first sample above threshold
    path2 = tmp_path / "trig-accel.mcap"
    with Recorder(path2, trigger=TriggerConfig(source="accel", max_triggers=1,
                                               post_s=1.0)) as rec2:
        for m in frames:
            rec2.on_frame(m)
    first_above = next(m for m in frames if m.arbitration_id == 0x120 and
                       m.timestamp >= t0 + 3.0125 - 1e-9)
    rx_ns = round(first_above.timestamp * 1e9)
    sample = next(s for s in mcapio.iter_samples(path2, ["ACCEL"]) if s.rx_t_ns == rx_ns)
    (t_trig,) = rec2.close().trigger_times_ns
    assert t_trig == sample.t_ns  # exactly the sample time of the crossing sample
    assert abs(t_trig - rx_ns) < 1000  # float timestamps: sub-µs


def test_continuous_mode_marks_and_one_file_per_trigger(make_frame: MakeFrame,
                                                         tmp_path: Path) -> None:
    t0 = 1_700_000_200.0
    first = _drop_test(make_frame, t0, release_at_s=1.5, seconds=4.0)
    second = _drop_test(make_frame, t0 + 4.0, release_at_s=1.5, seconds=4.0)
    frames = first + second  # the second test's counters restart: counted as a gap, harmless
    cont = tmp_path / "cont.mcap"
    with Recorder(cont, trigger=TriggerConfig(source="release", mode="continuous",
                                              post_s=1.0)) as rec:
        for m in frames:
            rec.on_frame(m)
    s = rec.close()
    assert len(s.trigger_times_ns) == 2 and s.paths == (cont,)
    assert sum(1 for _ in mcapio.iter_raw(cont)) == len(frames)
    single = tmp_path / "single.mcap"
    with Recorder(single, trigger=TriggerConfig(source="release", post_s=1.0, pre_s=0.5)) as r2:
        for m in frames:
            r2.on_frame(m)
    s2 = r2.close()
    assert s2.paths == (single, tmp_path / "single-002.mcap")
    for p, t in zip(s2.paths, s2.trigger_times_ns, strict=True):
        raw = list(mcapio.iter_raw(p))
        assert raw[0].t_ns <= t - 500_000_000 and raw[-1].t_ns < t + 1_000_000_000
        assert int(mcapio.read_summary_metadata(p)["trigger_time_ns"]) == t


def test_close_mid_window_finishes_the_file(make_frame: MakeFrame, tmp_path: Path) -> None:
    t0 = 1_700_000_400.0
    frames = _drop_test(make_frame, t0, release_at_s=1.2, seconds=2.0)
    path = tmp_path / "mid.mcap"
    rec = Recorder(path, trigger=TriggerConfig(source="release", post_s=5.0))
    for m in frames:  # stops 0.8 s into a 5 s post window
        rec.on_frame(m)
    s = rec.close()
    assert s.paths == (path,) and len(s.trigger_times_ns) == 1
    raw = list(mcapio.iter_raw(path))
    assert raw[-1].t_ns == round(frames[-1].timestamp * 1e9)
    assert mcapio.read_summary_metadata(path)["trigger_time_ns"] == str(s.trigger_times_ns[0])
    # armed but never fired: no file at all
    none = tmp_path / "none.mcap"
    with Recorder(none, trigger=TriggerConfig(source="release")) as rec2:
        for m in frames[:500]:
            rec2.on_frame(m)
    assert rec2.close().paths == () and not none.exists()


def test_chunks_are_bounded_in_time(make_frame: MakeFrame, vchannel: str,
                                    tmp_path: Path) -> None:
    path = tmp_path / "chunks.mcap"
    rx = can.Bus(interface="virtual", channel=vchannel)
    tx = can.Bus(interface="virtual", channel=vchannel)
    rec = Recorder(path, chunk_interval_s=0.25, sample_rates_hz={"STRAIN": 500.0})
    stop = threading.Event()

    def paced() -> None:
        t0 = time.perf_counter()
        for i in range(800):  # 1.6 s at 500 Hz, absolute schedule
            tx.send(make_frame("STRAIN", 0.0, i))
            time.sleep(max(0.0, t0 + (i + 1) / 500 - time.perf_counter()))
        time.sleep(0.3)  # idle bus: the open chunk must still be closed in time
        stop.set()

    th = threading.Thread(target=paced)
    th.start()
    record_bus(rx, rec, stop=stop, handle_signals=False)
    th.join()
    rx.shutdown()
    tx.shutdown()
    spans = []
    with open(path, "rb") as fh:
        for r in StreamReader(fh, emit_chunks=True).records:
            if isinstance(r, Chunk):
                spans.append((r.message_end_time - r.message_start_time) / 1e9)
    # by size alone (8 MiB) this would be one chunk; by time it is several, none near 1 s
    # (interval 0.25 s; the slack is for a loaded machine delaying the recording thread)
    assert len(spans) >= 3
    assert max(spans) < 0.9


def test_marks_errors_and_double_close(make_frame: MakeFrame, tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    rec = Recorder(path)
    rec.on_frame(make_frame("STRAIN", 1_700_000_000.0, 0))
    rec.mark("bus_down", t_ns=1_700_000_000_100_000_000, source="socketcan:vcan0",
             detail="down")
    rec.mark("bus_up", t_ns=1_700_000_000_900_000_000, source="socketcan:vcan0")
    rec.set_rx_overflows(3)
    with pytest.raises(ConfigError, match="bus_explode"):
        rec.mark("bus_explode")
    s = rec.close()
    assert rec.close() is s and s.bus_down_count == 1 and s.rx_overflows == 3
    with pytest.raises(RecordingError, match=r"m\.mcap"):
        rec.on_frame(make_frame("STRAIN", 1_700_000_001.0, 1))
    kinds = [e.kind for e in mcapio.iter_events(path)]
    assert "bus_down" in kinds and "bus_up" in kinds
    assert mcapio.read_summary_metadata(path)["rx_overflows"] == "3"
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RecordingError, match="cannot create"):
        Recorder(blocker / "sub" / "x.mcap")


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_disk_full_is_a_recording_error() -> None:
    with pytest.raises(RecordingError, match=r"/dev/full: cannot write recording"):
        Recorder("/dev/full")


def test_cli_record_runs_and_reports(tmp_path: Path, vchannel: str) -> None:
    out = tmp_path / "cli.mcap"
    res = subprocess.run(
        [sys.executable, str(HELPER), vchannel, "1000", "--", "-o", str(out),
         "--duration", "1.0", "--test-id", "9", "--mass-left", "5", "-q"],
        capture_output=True, text=True, timeout=60, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert "recorded" in res.stdout and "dropped frames: 0" in res.stdout
    info = mcapinfo.read_info(out)
    assert 500 < info.frames < 1500 and info.dropped_total == 0
    assert info.metadata[TEST_METADATA]["test_id"] == "9"
    bad = subprocess.run(
        [sys.executable, "-m", "rigtwin.cli", "record", "-i", "virtual", "-c", vchannel,
         "-o", str(tmp_path / "x.mcap"), "--sample-rate", "STRAIN=fast"],
        capture_output=True, text=True, timeout=60, cwd=REPO)
    assert bad.returncode == 1
    assert bad.stderr.startswith("rigtwin record: error: --sample-rate") and "Traceback" \
        not in bad.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_stop_signal_writes_every_frame_already_received(
        sig: signal.Signals, make_frame: MakeFrame, vchannel: str, tmp_path: Path) -> None:
    """The queue is full when the signal comes (sent from inside the first frame's handling,
    so deterministically mid-backlog): every frame received before it is in the file."""
    n = 3000
    path = tmp_path / "stop.mcap"
    with can.Bus(interface="virtual", channel=vchannel) as rx, \
            can.Bus(interface="virtual", channel=vchannel) as tx:
        payloads = [bytes(make_frame("STRAIN", 0.0, i, axle_left_mV=float(i % 30)).data)
                    for i in range(n)]
        for data in payloads:
            tx.send(can.Message(arbitration_id=_STRAIN_ID, data=data,
                                is_extended_id=False))
        sent: list[int] = []

        def signal_once(item: object) -> None:
            if not sent and isinstance(item, DecodedSample):  # i.e. in record_bus
                sent.append(rx.queue.qsize())  # type: ignore[attr-defined]
                os.kill(os.getpid(), sig)

        rec = Recorder(path, listeners=[signal_once])
        summary = record_bus(rx, rec)  # no duration: only the signal ends it
    assert sent and sent[0] >= n - 300  # the signal came with (nearly) all of them queued
    frames = list(mcapio.iter_raw(path))
    assert summary.frames == summary.frames_written == len(frames) == n
    assert [f.data for f in frames] == payloads  # every one, in order
    assert summary.stop_drained_frames >= n - 300
    notes = [e.detail for e in mcapio.iter_events(path) if e.kind == "note"]
    assert any(f"stop: {summary.stop_drained_frames} queued frames written" in d for d in notes)
    assert signal.getsignal(signal.SIGHUP) is not None  # our handler is gone again


def test_emulate_record_stops_on_ctrl_c_and_keeps_its_frames(tmp_path: Path) -> None:
    out = tmp_path / "em.mcap"
    # a short test sent slowly (release 7.5 s in): the stop comes before the trigger
    proc = subprocess.Popen(
        [sys.executable, "-m", "rigtwin.cli", "emulate", "-i", "virtual", "-c",
         f"emu-int-{os.getpid()}", "--record", str(out), "--pre", "1.5", "--post", "0.3",
         "--rate-scale", "0.2", "--seed", "5"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    for line in proc.stderr:  # wait until it streams
        if line.startswith("sending"):
            break
    time.sleep(1.0)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out_text, err = proc.communicate(timeout=60)
    took = time.monotonic() - t0
    print(f"emulate --record: SIGINT to exit {took:.2f} s (target 0.5 s for the file; "
          "the rest is interpreter teardown)")
    assert proc.returncode == 0, err
    assert "stopped early" in out_text and "Traceback" not in err
    assert took < 5.0  # 10x the 0.5 s target
    info = mcapinfo.read_info(out)  # complete, with what the pre-trigger buffer held
    assert info.frames > 100 and info.metadata[SUMMARY_METADATA]["frames"] == str(info.frames)
    notes = [e.detail for e in mcapio.iter_events(out) if e.kind == "note"]
    assert any("stopped before the trigger fired" in d for d in notes)
