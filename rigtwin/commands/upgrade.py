"""``rigtwin upgrade``: convert a format 1 (JSON) recording to format 2 (protobuf), or a
format 2 recording to its other layout (``--layout per-sample|batched``)."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Sequence

from rigtwin.commands._common import add_layout_argument, run_reporting_errors
from rigtwin.commands._progress import progress_bar
from rigtwin.commands._rewrite import rewrite_parser, run_rewrite


def build_parser() -> argparse.ArgumentParser:
    p = rewrite_parser(
        "upgrade",
        "Convert a recording of format 1 (JSON messages) to format 2 (protobuf, what 'rigtwin "
        "record' writes now), or a format 2 recording to the other layout: the same frames, "
        "samples, events, attachments and metadata, streamed in one pass.",
        input_metavar="OLD.mcap", input_help="format 1 or 2 recording",
        output_metavar="NEW.mcap",
        output_help="format 2 copy (must not exist, and is never OLD itself)")
    add_layout_argument(p, default=None)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("upgrade", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from daq.mcapio import McapSource
    from daq.mcaplayout import relayout
    from daq.mcapupgrade import upgrade
    from daq.outputs import check_output

    with McapSource(args.input) as src:
        stats = src.summary.statistics
        total = int(stats.message_count) if stats else None
        version, layout = src.format_version, src.layout
    want = args.layout or ("batched" if version == 2 and layout == "per-sample"
                           else "per-sample")
    if version != 2 and want == "per-sample":
        return run_rewrite("upgrade", args, upgrade, total=total, unit="msg")
    check_output(args.output, force=args.force, inputs=(args.input,),
                 what="upgraded recording")
    with progress_bar("upgrade", total=total, unit="msg", unit_scale=True,
                      quiet=args.quiet) as update:
        if version == 2:
            print(relayout(args.input, args.output, want, force=args.force,
                           progress=update).format())
            return 0
        # format 1 to batched: through a per-sample copy beside the output
        tmp = args.output.with_name(args.output.name + ".per-sample.part")
        try:
            print(upgrade(args.input, tmp, force=True, progress=update).format())
            print(relayout(tmp, args.output, want, force=args.force).format())
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()
    return 0
