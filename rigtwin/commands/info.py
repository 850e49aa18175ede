"""``rigtwin info``: summarise an MCAP recording (channels, counts, duration, drops, trigger)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from rigtwin.commands._common import run_reporting_errors


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin info",
        description="Summarise a rig recording: channels and message counts, duration, dropped "
                    "frames and other counter anomalies per message, gaps, trigger time(s), "
                    "test metadata and attachments. Every chunk is CRC-checked and "
                    "decompressed; exit 1 when one is damaged.",
    )
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("info", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.mcapio import read_info
    from daq.schema import SUMMARY_METADATA, TEST_METADATA

    info = read_info(args.file)
    if args.json:
        print(json.dumps(info.to_json(), indent=2))
        return 1 if info.damaged else 0
    print(f"file:      {info.path} ({info.file_size_bytes / 1e6:.2f} MB, "
          f"{info.chunk_count} chunks, format {info.format_version})")
    print(f"duration:  {info.duration_s:.3f} s, {info.frames} raw frames, "
          f"{info.message_count} messages")
    print("channels:")
    width = max((len(t) for t in info.channels), default=0)
    for topic, count in sorted(info.channels.items()):
        print(f"  {topic:<{width}}  {count}")
    drops = ", ".join(f"{k} {v}" for k, v in sorted(info.dropped.items())) or "none"
    print(f"dropped:   {info.dropped_total} ({drops})")
    others = [(k, v) for k, v in info.counters.items() if k != "dropped"]
    if others:
        print("counters:  " + "; ".join(
            f"{k.replace('_', ' ')} " + ", ".join(f"{m} {n}" for m, n in sorted(v.items()))
            for k, v in others))
    t0 = info.start_ns
    lost = [g for g in info.gaps if g.kind != "dropped frames"]
    print(f"gaps:      {len(lost)}" + (f" ({sum(g.duration_s for g in lost):.3f} s without "
                                        "data)" if lost else ""))
    for g in lost:
        print(f"  {g.format(t0)}")
    print(f"chunks:    {info.chunk_count} checked (CRC and decompression) in "
          f"{info.verify_s:.3f} s: " + (f"{len(info.damaged)} DAMAGED" if info.damaged
                                         else "all intact"))
    for d in info.damaged:
        rel = "" if t0 is None else f" (+{(d.start_ns - t0) / 1e9:.3f} .. " \
            f"+{(d.end_ns - t0) / 1e9:.3f} s)"
        print(f"  damaged chunk at byte {d.offset}: data {d.start_ns}..{d.end_ns} ns{rel} "
              f"unreadable: {d.reason}")
    if info.event_counts:
        print("events:    " + ", ".join(f"{k} {v}" for k, v in sorted(info.event_counts.items())))
    if info.trigger_times_ns:
        t0 = info.start_ns or 0
        print("trigger:   " + ", ".join(f"{t} ns (+{(t - t0) / 1e9:.6f} s)"
                                        for t in info.trigger_times_ns))
    else:
        print("trigger:   none")
    test = info.metadata.get(TEST_METADATA, {})
    if test:
        print("test:      " + ", ".join(f"{k}={v}" for k, v in test.items() if v))
    summ = info.metadata.get(SUMMARY_METADATA)
    if summ is None:
        print("summary:   missing (recording not closed?)")
    elif summ.get("recovered") == "true":
        print(f"summary:   recovered from {summ.get('recovered_from', '?')}")
    print("attachments: " + (", ".join(info.attachments) or "none"))
    if info.damaged:
        print(f"rigtwin info: error: {info.path}: {len(info.damaged)} damaged chunk(s); "
              f"'rigtwin recover {info.path} OUT.mcap' keeps the rest and marks the gaps",
              file=sys.stderr)
        return 1
    return 0
