"""rigtwin record / play / emulate on the real Linux SocketCAN stack (vcan0 in the QEMU VM).

All scenarios ran in one VM boot (``vm_run`` in conftest.py); each test here judges one
scenario's evidence on the host. References are independent of the code under test: can-utils'
candump (kernel timestamps, own socket), the plain mcap reader, and cantools for decoding.
"""

from __future__ import annotations

import itertools
import json
import xml.etree.ElementTree as ET
from typing import Any

import cantools
import pytest

from daq.schema import (
    CONFIG_ATTACHMENT,
    DBC_ATTACHMENT,
    DEFAULT_DBC,
    LOG_SCHEMA_NAME,
    TEST_METADATA,
)
from tests.vm.conftest import VmRun
from tests.vm.vmcheck import Frame, Recording, parse_candump, percentile, read_recording

pytestmark = pytest.mark.vm

# Recorder and candump read the *same* kernel skb timestamp (SO_TIMESTAMPNS vs SO_TIMESTAMP);
# candump truncates to µs and the recorder passes the time through a float in python-can's
# Message, so 2 µs covers both roundings. A user-space timestamp would be off by far more.
SAME_STAMP_TOL_NS = 2_000


def _cansend_frame(spec: str) -> tuple[int, bool, bytes, bool]:
    """The (id, extended, data, remote) a ``cansend`` argument puts on the bus."""
    ident, payload = spec.split("#")
    remote = payload.startswith("R")
    return (int(ident, 16), len(ident) == 8, b"" if remote else bytes.fromhex(payload), remote)


def _first_mismatch(got: list[Frame], want: list[Frame]) -> str:
    for i, (a, b) in enumerate(zip(got, want, strict=False)):
        if a.key != b.key:
            return f"frame {i}: recorded {a} but candump saw {b}"
    return f"lengths differ: {len(got)} vs {len(want)}"


def _assert_same_frames(got: list[Frame], want: list[Frame]) -> None:
    assert [f.key for f in got] == [f.key for f in want], _first_mismatch(got, want)


def _assert_finished_file(rec: Recording) -> None:
    """Written completely: summary metadata, DBC and config attachments, format 2 schemas."""
    assert rec.summary, f"{rec.path}: no rigtwin.summary metadata"
    assert TEST_METADATA in rec.metadata
    assert rec.attachments[DBC_ATTACHMENT] == DEFAULT_DBC.read_bytes()
    json.loads(rec.attachments[CONFIG_ATTACHMENT])
    assert rec.schemas["/can/raw"] == "rigtwin.CanDataFrame"
    assert rec.metadata[TEST_METADATA]["format_version"] == "2"
    assert rec.schemas["/events"] == LOG_SCHEMA_NAME  # foxglove.Log


# ------------------------------------------------------------------------- (a) record
def test_record_matches_candump_frame_by_frame(vm_run: VmRun) -> None:
    sc = vm_run.scenario("record")
    assert sc.result["record"]["returncode"] == 0, sc.result["record"]["stderr"]
    rec = read_recording(sc.path("mcap"))
    ref = parse_candump(sc.path("candump_log"))
    sent = sc.result["sent"]
    assert len(ref) == sent, "candump (the reference) itself missed frames"
    assert len(rec.raw) == sent, f"recorded {len(rec.raw)} of {sent} frames"
    _assert_same_frames(rec.raw, ref)
    # the hand-made frames (standard, extended, empty, remote, bad length) exactly as sent
    singles = sc.result["singles"]
    assert [f.key for f in rec.raw[: len(singles)]] == [_cansend_frame(s) for s in singles]
    # timestamps: the kernel's receive time, in order, log_time = timestamp_ns (schema)
    worst = max(abs(a.t_ns - b.t_ns) for a, b in zip(rec.raw, ref, strict=True))
    assert worst <= SAME_STAMP_TOL_NS, f"recorded times differ from candump by {worst} ns"
    assert rec.raw_log_time_ns == [f.t_ns for f in rec.raw]
    assert all(b.t_ns >= a.t_ns for a, b in itertools.pairwise(rec.raw))
    for j in rec.raw_json:
        assert j["BusChannel"] == "vcan0"
        assert j["DataLength"] == len(j["DataBytes"]) and j["DLC"] == j["DataLength"]
        assert not j["EDL"] and not j["ErrorFrame"]
    # the file tells the same story in its summary
    _assert_finished_file(rec)
    assert int(rec.summary["frames"]) == sent
    # 110#0102 (STRAIN with 2 bytes), and whatever random frame happened to hit a DBC id
    db: Any = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    lengths = {m.frame_id: m.length for m in db.messages}
    bad = sum(1 for f in ref if not f.extended and f.can_id in lengths
              and len(f.data) != lengths[f.can_id])
    assert bad >= 1 and int(rec.summary["bad_length_frames"]) == bad
    assert rec.summary["rx_overflows"] == "0"
    assert f"recorded {sent} frames" in sc.result["record"]["stdout"]


def test_record_decodes_rig_frames_like_cantools(vm_run: VmRun) -> None:
    """The ACCEL frames cangen sent (id 0x120) decode to what cantools makes of the bytes."""
    sc = vm_run.scenario("record")
    rec = read_recording(sc.path("mcap"))
    db: Any = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    raw = {f.t_ns: f for f in rec.raw if f.can_id == 0x120 and not f.extended and
           len(f.data) == 8}
    samples = rec.signals.get("ACCEL", [])
    assert len(raw) >= 100  # cangen -I 120 sent 100; random ids may add one
    assert len(samples) == len(raw)
    for s in samples:
        want = db.decode_message(0x120, raw[s["rx_timestamp_ns"]].data, decode_choices=False)
        for name, value in want.items():
            assert s[name] == pytest.approx(float(value), abs=1e-9), name


# ------------------------------------------------------------------------- (b) play
def test_play_reproduces_the_recording_on_the_bus(vm_run: VmRun) -> None:
    sc = vm_run.scenario("play")
    play = sc.result["play"]
    assert play["returncode"] == 0, play["stderr"]
    src = read_recording(vm_run.out / sc.result["input"])
    seen = parse_candump(sc.path("candump_log"))
    report = json.loads(play["stdout"])
    assert report["frames_sent"] == len(src.raw)
    _assert_same_frames(seen, src.raw)  # every frame, in order, incl. remote and extended
    # Relative timing as candump saw it vs. the recording (TCG: ~25x slower CPU, shared host):
    # measured and reported, not bounded (a loaded host delays frames by hundreds of ms; the
    # figures on an idle machine are in docs/vm-tests.md). What holds under any load: the schedule
    # is absolute and never early, so no frame reaches the bus sooner after the first than
    # recorded, less the first frame's own lateness (at most the player's max error) and its
    # kernel delay (20 ms allowed under TCG).
    err_ms = [((b.t_ns - seen[0].t_ns) - (a.t_ns - src.raw[0].t_ns)) / 1e6
              for a, b in zip(src.raw, seen, strict=True)]
    abs_ms = [abs(e) for e in err_ms]
    print(f"\nplay over vcan0 (TCG): timing error as candump saw it p50 "
          f"{percentile(abs_ms, 50):.2f} ms, p99 {percentile(abs_ms, 99):.2f} ms, "
          f"end {err_ms[-1]:.2f} ms")
    early_ms = report["timing_error_s"]["max"] * 1e3 + 20.0
    assert min(err_ms) >= -early_ms, f"a frame went {-min(err_ms):.1f} ms early"
    span_rec = (src.raw[-1].t_ns - src.raw[0].t_ns) / 1e9
    span_bus = (seen[-1].t_ns - seen[0].t_ns) / 1e9
    assert span_bus >= span_rec - early_ms / 1e3
    # the player's own timing report agrees with what the bus saw
    assert report["timing_error_s"]["max"] * 1e3 >= percentile(abs_ms, 50) - 1.0


# ------------------------------------------------------------------------- (c) trigger
def test_emulator_to_triggered_recorder(vm_run: VmRun) -> None:
    sc = vm_run.scenario("trigger")
    r = sc.result
    assert r["emulate_returncode"] == 0, r["emulate"]["stderr"]
    assert r["record_returncode"] == 0, r["record"]["stderr"]
    emu = json.loads(r["emulate"]["stdout"])
    assert emu["completed"]
    rec = read_recording(sc.path("mcap"))
    _assert_finished_file(rec)
    triggers = rec.events_of("trigger")
    assert len(triggers) == 1, f"{len(triggers)} trigger events"
    t_trig = triggers[0]["timestamp_ns"]
    assert int(rec.summary["trigger_time_ns"]) == t_trig
    assert rec.summary["trigger_source"] == "release"
    # The trigger is the first status sample showing a magnet released after both held: judged
    # on the recorded content. How long after the emulator's release that sample came depends
    # on the TCG guest's scheduling: measured and reported, not bounded.
    status = rec.signals["RIG_STATUS"]
    held = [bool(x["magnet_left"] and x["magnet_right"]) for x in status]
    first_released = next(x for x, h, prev in zip(status[1:], held[1:], held, strict=True)
                          if prev and not h)
    assert t_trig == first_released["timestamp_ns"]
    print(f"trigger {(t_trig - emu['release_t_ns']) / 1e6:.1f} ms after the emulator's release")
    assert rec.events_of("release"), "release edge not recorded as an event"
    # The pre/post spans in sample time depend on how far the (TCG-slowed) emulator fell
    # behind its schedule: measured and reported. What the recorder guarantees is judged on
    # receive times against candump below: contiguous counters, and the window's frames.
    post_ns = r["rec_post_s"] * 1e9
    for msg in ("STRAIN", "ACCEL"):
        s = rec.signals[msg]
        print(f"{msg}: {(t_trig - s[0]['timestamp_ns']) / 1e9:.3f} s of samples before the "
              f"trigger ({r['rec_pre_s']} s window), {(s[-1]['timestamp_ns'] - t_trig) / 1e9:.3f}"
              f" s after ({r['rec_post_s']} s window)")
        counters = [x["counter"] for x in s]
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(counters)), msg
    print(f"pre_trigger_s in the summary: {rec.summary['pre_trigger_s']}")
    # nothing lost inside the window: it is a contiguous stretch of what candump saw
    ref = parse_candump(sc.path("candump_log"))
    assert len(ref) == emu["frames_sent"], "candump (the reference) missed frames"
    first = next(i for i, f in enumerate(ref) if abs(f.t_ns - rec.raw[0].t_ns) <= 2_000)
    _assert_same_frames(rec.raw, ref[first:first + len(rec.raw)])
    # it starts early enough: everything received in the pre window (before the receive time
    # of the status frame that fired) is kept. Known: the ring buffer keeps pre_s of receive
    # time, so a sender that fell behind its schedule leaves less than pre_s of sample time.
    (fired,) = [x for x in rec.signals["RIG_STATUS"] if x["timestamp_ns"] == t_trig]
    rx_trig = fired["rx_timestamp_ns"]
    print(f"trigger sample stamped {(rx_trig - t_trig) / 1e6:.1f} ms before its receive time; "
          f"file starts {(rx_trig - rec.raw[0].t_ns) / 1e9:.3f} s (receive time) before it")
    assert first > 0, "the file starts at the recorder's start: the pre window was not cut"
    # the window closed where it should, whatever the machine's speed: the last frame kept was
    # received before trigger + post, the next one candump saw at or after it
    end_ns = t_trig + post_ns
    assert rec.raw[-1].t_ns < end_ns, "frames after the post window kept"
    after = ref[first + len(rec.raw):]
    assert after and after[0].t_ns >= end_ns - 2_000, "post window closed early"
    assert rec.summary["dropped_total"] == "0" and rec.summary["rx_overflows"] == "0"
    assert not rec.events_of("gap")


# ------------------------------------------------------------------------- stop drains the queue
def test_stop_writes_every_frame_received_before_it(vm_run: VmRun) -> None:
    sc = vm_run.scenario("stop")
    r = sc.result
    assert r["record_returncode"] == 0, r["record"]["stderr"]
    rec = read_recording(sc.path("mcap"))
    _assert_finished_file(rec)
    ref = [f for f in parse_candump(sc.path("candump_log"))
           if f.t_ns <= r["t_stop_ns"] and f.can_id == r["id"]]
    assert len(ref) == r["burst"], "candump (the reference) missed frames"
    mine = [f for f in rec.raw if f.can_id == r["id"]]
    print(f"stop: {len(mine)} of {len(ref)} frames received before SIGINT written; "
          f"{rec.summary.get('frames', '?')} in the file")
    assert rec.summary["rx_overflows"] == "0", "the kernel dropped frames: burst too big"
    _assert_same_frames(mine, ref)
    notes = [e["detail"] for e in rec.events_of("note")]
    assert any(d.startswith("stop: ") for d in notes), notes


# ------------------------------------------------------------------------- (d) link down/up
def test_link_down_up_survived_and_marked(vm_run: VmRun) -> None:
    sc = vm_run.scenario("link")
    r = sc.result
    assert r["record"]["returncode"] == 0, r["record"]["stderr"]
    rec = read_recording(sc.path("mcap"))  # seeking reader: index and summary were written
    _assert_finished_file(rec)
    downs, ups = rec.events_of("bus_down"), rec.events_of("bus_up")
    assert len(downs) == 1 and len(ups) == 1, [e["kind"] for e in rec.events]
    t_down, t_up = downs[0]["timestamp_ns"], ups[0]["timestamp_ns"]
    # Each mark lies after the driver issued its command ('ip link set down' / 'up'), in order;
    # the recorder polls the link every 0.1 s, so a mark may trail its command: 1 s allowed (10x,
    # for a loaded TCG guest). How long a command itself takes under TCG varies, so no bound
    # relative to its end.
    assert r["t_down_ns"] <= t_down <= r["t_up_ns"] + 1.0e9
    assert r["t_up_start_ns"] <= t_up <= r["t_up_ns"] + 1.0e9
    assert t_down < t_up
    n = r["frames_per_phase"]
    before = [f for f in rec.raw if f.can_id == 0x7A0]
    after = [f for f in rec.raw if f.can_id == 0x7A1]
    assert len(before) == n and len(after) == n, (len(before), len(after))
    assert before[-1].t_ns < t_down
    assert after[0].t_ns > t_up, "recording did not continue after the link came back"
    _assert_same_frames(rec.raw, parse_candump(sc.path("candump_log")))
    assert int(rec.summary["frames"]) == 2 * n
    counts = json.loads(rec.summary["event_counts"])
    assert counts["bus_down"] == 1 and counts["bus_up"] == 1


# ------------------------------------------------------------------------- (e) rx overflow
def test_rx_queue_overflow_counted(vm_run: VmRun) -> None:
    """With the kernel's default socket buffer, frames dropped while the recorder was stalled
    are counted exactly (SO_RXQ_OVFL); the recorder's own large buffer loses none."""
    sc = vm_run.scenario("overflow")
    r = sc.result
    for name in ("small", "big"):
        assert r["record"][name]["returncode"] == 0, r["record"][name]["stderr"]
    small = read_recording(sc.dir / r["mcap"]["small"])
    flood = [f for f in small.raw if f.can_id == 0x7B0]
    tail = [f for f in small.raw if f.can_id == 0x7B1]
    dropped = int(small.summary["rx_overflows"])
    assert 0 < len(flood) < r["flood"], "the flood did not overflow the default socket queue"
    # exact accounting: every frame of the flood is either in the file or counted as dropped
    assert len(flood) + dropped == r["flood"]
    assert sum(e["data"]["dropped"] for e in small.events_of("rx_overflow")) == dropped
    # the queue kept the earliest frames: cangen -D i numbers them (little-endian) 0, 1, 2...
    assert [int.from_bytes(f.data, "little") for f in flood] == list(range(len(flood)))
    assert len(tail) == r["tail"]
    assert f"rx overflows: {dropped}" in r["record"]["small"]["stdout"]
    big = read_recording(sc.dir / r["mcap"]["big"])
    big_flood = [f for f in big.raw if f.can_id == 0x7B0]
    assert [int.from_bytes(f.data, "little") for f in big_flood] == list(range(r["flood"]))
    assert big.summary["rx_overflows"] == "0" and not big.events_of("rx_overflow")


# ------------------------------------------------------------------------- unit tests in the VM
def test_vcan0_unit_tests_of_the_suite_pass_in_the_vm(vm_run: VmRun) -> None:
    """tests/daq's socketcan tests skip on the host (no CAN); here they ran on vcan0."""
    sc = vm_run.scenario("pytest")
    out = sc.result["pytest"]["stdout"] + sc.result["pytest"]["stderr"]
    suite = ET.parse(sc.path("junit")).getroot()
    suite = suite if suite.tag == "testsuite" else suite[0]
    counts = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}
    assert sc.result["returncode"] == 0, out
    assert counts["tests"] >= 1 and counts["failures"] == counts["errors"] == 0, (counts, out)
    assert counts["skipped"] == 0, f"skipped inside the VM: {out}"
