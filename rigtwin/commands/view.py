"""``rigtwin view``: open a written dashboard (.rrd) in Rerun's viewer.

With a display the native viewer opens; without one (a rig PC over SSH, a CI box), ``--web``
serves the web viewer on 127.0.0.1 only and prints the address (forward it with
``ssh -L PORT:127.0.0.1:PORT``). The .rrd is handed to the browser by a small local HTTP server,
which idles at no CPU, rather than through rerun's gRPC proxy.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path

from rigtwin.commands._common import MAX_WALL_S, float_in, int_in, run_reporting_errors
from twin.errors import ViewerError

RRD_MAGIC = b"RRF2"  # the Rerun file header (rerun-sdk 0.41)
MCAP_MAGIC = b"\x89MCAP"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigtwin view",
        description=(
            "Open a dashboard recording (.rrd, from 'rigtwin replay --rrd', 'rigtwin demo' or "
            "'rigtwin live --rrd') in Rerun's native viewer, or with --web in the web viewer "
            "served on 127.0.0.1. Stops with Ctrl-C."
        ),
    )
    p.add_argument("rrd", type=Path, help="the .rrd file")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer on 127.0.0.1 instead of opening a window "
                        "(the default when no display is available)")
    p.add_argument("--web-viewer-port", type=int_in(0, 65535), default=9090, metavar="PORT",
                   help="web viewer port on 127.0.0.1 (default: %(default)s; 0 = any free)")
    p.add_argument("--renderer", default="webgl", choices=("webgl", "webgpu"),
                   help="web viewer renderer (default: %(default)s; WebGPU fails on software "
                        "rendering)")
    p.add_argument("--duration", type=float_in(0.0, MAX_WALL_S), default=None, metavar="S",
                   help="stop serving after S seconds (default: until Ctrl-C)")
    return p


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _not_an_rrd(path: Path) -> str:
    """Why ``path`` is not a complete Rerun recording, or '' when it is one."""
    try:
        with path.open("rb") as fh:
            head = fh.read(8)
    except OSError as exc:
        return f"cannot read: {exc.strerror}"
    if not head:
        return "empty file, not a Rerun recording (.rrd)"
    if head.startswith(RRD_MAGIC):
        return _incomplete_rrd(path)
    if head.startswith(MCAP_MAGIC):
        return ("this is an MCAP recording, not a dashboard; 'rigtwin replay FILE.mcap --rrd "
                "OUT.rrd' writes one")
    return "not a Rerun recording (.rrd): bad file header"


def _incomplete_rrd(path: Path) -> str:
    """Why an .rrd with a good header is truncated or empty, read with rerun's own reader.

    A closed .rrd (rerun-sdk 0.41) ends with a footer (the manifest of its chunks); a truncated
    one, or one whose writer was killed, lacks it, and a cut inside a message fails to decode.
    Reads the footer and decodes the first chunk only: ~5 ms for a 1.8 MB dashboard.
    """
    try:
        import rerun.chunk
    except ImportError:  # no SDK: the viewer will have to judge (the header is right)
        return ""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = rerun.chunk.RrdReader(str(path))
            if not reader.recordings():
                return "truncated: no recording in it (only the file header)"
            no_footer = any("footer" in str(w.message) for w in caught)
            if no_footer:
                return ("truncated: it ends without the footer a closed Rerun recording has "
                        "(the writer was stopped, or the file cut short)")
            if next(iter(reader.store().stream()), None) is None:
                return "empty: the recording holds no data"
        except (RuntimeError, ValueError, OSError) as exc:
            why = str(exc).partition(": ")[2] if str(path) in str(exc) else str(exc)
            return f"truncated or corrupt Rerun recording: {why or exc}"
    return ""


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors("view", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    from twin.views.webviewer import rerun_binary, serve_rrd

    if not args.rrd.is_file():
        raise ViewerError(f"{args.rrd}: no such file")
    problem = _not_an_rrd(args.rrd)
    if problem:
        raise ViewerError(f"{args.rrd}: {problem}")
    try:
        if not args.web and _has_display():
            import subprocess

            subprocess.Popen([str(rerun_binary()), str(args.rrd)])
            print(f"opened {args.rrd} in the native viewer")
            return 0
        # SIGTERM must unwind like Ctrl-C, or the viewer child outlives us
        signal.signal(signal.SIGTERM, lambda _s, _f: sys.exit(0))
        with serve_rrd(args.rrd, web_viewer_port=args.web_viewer_port,
                       renderer=args.renderer) as viewer:
            print(f"web viewer for {args.rrd} (127.0.0.1 only): {viewer.url}", flush=True)
            print("Ctrl-C stops it.", flush=True)
            threading.Event().wait(args.duration)
    except KeyboardInterrupt:  # Ctrl-C is how a served viewer is meant to stop: success
        return 0
    return 0
