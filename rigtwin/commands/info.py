"""``rigtwin info``: summarise a recording (channels, counts, duration, drops, trigger): an MCAP
file or any CAN log python-can reads (decoded on the fly with ``--dbc``)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rigtwin.commands._common import (
    add_dbc_argument,
    add_filter_argument,
    add_rig_argument,
    rig_dbc,
    run_reporting_errors,
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin info",
        description="Summarise a rig recording: channels and message counts, duration, dropped "
                    "frames and other counter anomalies per message, gaps, trigger time(s), "
                    "test metadata and attachments, from the MCAP summary section and the "
                    "chunks holding events (each read chunk is CRC-checked); --verify checks "
                    "every chunk. Exit 1 when a damaged chunk is found. A CAN log (.asc .blf "
                    ".log .csv .trc .db .mf4) is decoded on the fly as 'rigtwin import' would.",
    )
    p.add_argument("file", type=Path, metavar="FILE", help="MCAP recording or CAN log")
    add_dbc_argument(p)
    add_filter_argument(p)
    p.add_argument("--verify", action="store_true",
                   help="CRC-check and decompress every chunk (about 5 s per hour of "
                        "recording; default: only the chunks read for the summary)")
    p.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
    add_rig_argument(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("info", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.canfilter import parse_filters
    from daq.logsource import SOURCE_METADATA
    from daq.schema import SUMMARY_METADATA, TEST_METADATA
    from daq.sourceinfo import recording_info

    info = recording_info(args.file, dbc=rig_dbc(args.rig, args.dbc),
                          filters=parse_filters(args.can_filter), verify=args.verify)
    log = info.metadata.get(SOURCE_METADATA) if info.chunk_count == 0 else None
    rig = rig_lines(args.rig, info.channels) if args.rig is not None else None
    if args.json:
        out = info.to_json()
        if rig is not None:
            out["rig"] = rig[1]
        print(json.dumps(out, indent=2))
        return 1 if info.damaged else 0
    chunks = ("" if log is not None
              else f", {info.chunk_count} chunks, format {info.format_version}"
              + (f" {info.layout}" if info.layout != "per-sample" else ""))
    print(f"file:      {info.path} ({info.file_size_bytes / 1e6:.2f} MB{chunks})")
    print(f"duration:  {info.duration_s:.3f} s, {info.frames} raw frames, "
          f"{info.message_count} messages")
    print("channels:" + (" (MCAP messages: one per batch)" if info.layout == "batched" else ""))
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
    if log is not None:
        print(f"source:    {log['source_format']} log, sha256 {log['source_sha256']}, decoded "
              f"with {log['dbc_file']}, times to {int(log['timestamp_resolution_ns']) // 1000} us")
    else:
        state = f"{len(info.damaged)} DAMAGED" if info.damaged else "all intact"
        if info.verified:
            print(f"chunks:    {info.chunk_count} checked (CRC and decompression) in "
                  f"{info.verify_s:.3f} s: {state}")
        else:
            print(f"chunks:    {info.chunk_count}, those read checked: "
                  + (state if info.damaged else "intact") + " (--verify checks every one)")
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
    if test and log is None:
        print("test:      " + ", ".join(f"{k}={v}" for k, v in test.items() if v))
    summ = info.metadata.get(SUMMARY_METADATA)
    if log is not None:
        pass  # a log has no summary record: everything above was computed from its frames
    elif summ is None:
        print("summary:   missing (recording not closed?)")
    elif summ.get("recovered") == "true":
        print(f"summary:   recovered from {summ.get('recovered_from', '?')}")
    print("attachments: " + (", ".join(info.attachments) or "none"))
    if rig is not None:
        print("\n".join(rig[0]))
    if info.damaged:
        print(f"rigtwin info: error: {info.path}: {len(info.damaged)} damaged chunk(s); "
              f"'rigtwin recover {info.path} OUT.mcap' keeps the rest and marks the gaps",
              file=sys.stderr)
        return 1
    return 0


def rig_lines(path: Path, channels: dict[str, int]) -> tuple[list[str], dict[str, Any]]:
    """Which measurement of the rig file the recording has (decoded-signal channels), as
    lines and as JSON."""
    from daq.schema import SIGNALS_PREFIX
    from twin.analysis.rigfile import load_rig  # lazy: only with --rig

    rig = load_rig(path)
    lines = [f"rig:       {rig.name} ({rig.origin}, DBC {rig.dbc_path.name})"]
    found: dict[str, Any] = {}
    for key, ref in rig.signals.items():
        n = channels.get(SIGNALS_PREFIX + ref.message, 0)
        scale = f" x {ref.factor:g}" if ref.factor != 1.0 else ""
        lines.append(f"  {key:<13} {ref.message}.{ref.signal}{scale}: "
                     + (f"{n} samples" if n else "NOT IN THE RECORDING"))
        found[key] = {"message": ref.message, "signal": ref.signal, "factor": ref.factor,
                      "samples": n}
    for ch, g in rig.gauges.items():
        lines.append(f"  gauge {ch}: {g.gain_mv_per_rad:g} mV/rad ({g.source})")
    return lines, {"file": rig.origin, "name": rig.name, "measurements": found}
