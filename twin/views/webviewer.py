"""Rerun viewers run as child processes of the ``rerun`` CLI, every socket bound to 127.0.0.1.

* :func:`serve_rrd` -- a finished ``.rrd`` in the web viewer: a tiny CORS HTTP server hands the
  file to the browser and ``rerun --serve-web --bind 127.0.0.1 ... http://127.0.0.1:Q/f.rrd``
  serves only the viewer's web app. (Serving a file through rerun's gRPC proxy instead keeps
  one core at 100 % while idle.)
* :func:`start_live_web_viewer` -- the gRPC proxy plus web app (``rerun --serve-web --bind
  127.0.0.1 --port G --web-viewer-port P``) that a live recording stream connects to; it idles at
  ~0 % CPU and costs ~1 % of a core while 6 k samples/s stream through it.
* :func:`start_native_viewer` -- a native viewer window listening on 127.0.0.1 only.

rerun's own Python serve helpers bind 0.0.0.0, hence the CLI. No ``rerun`` import here.
"""

from __future__ import annotations

import functools
import http.server
import importlib.util
import shutil
import socket
import subprocess
import tempfile
import threading
import time
import urllib.parse
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from twin.errors import ViewerError

HOST = "127.0.0.1"


def rerun_binary() -> Path:
    """Path of the ``rerun`` CLI executable shipped with rerun-sdk (else the one on PATH)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        exe = Path(spec.origin).parent / "rerun"
        if exe.is_file():
            return exe
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError("rerun CLI binary not found (rerun-sdk's rerun_cli package or PATH)")
    return Path(found)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        port: int = s.getsockname()[1]
        return port


def _stderr_tail(proc: subprocess.Popen[bytes]) -> str:
    log = getattr(proc, "_rigtwin_log", None)
    if log is None:
        return ""
    log.seek(0)
    text: str = log.read().decode(errors="replace")
    return text.strip()[-800:]


def _wait_port(port: int, proc: subprocess.Popen[bytes], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err = _stderr_tail(proc)
            raise ViewerError(f"{what} exited with code {proc.returncode}: {err}")
        try:
            socket.create_connection((HOST, port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise ViewerError(f"{what} did not listen on {HOST}:{port} within {timeout_s:.0f} s")


class _CorsFileHandler(http.server.SimpleHTTPRequestHandler):
    """Serves one file with CORS (the viewer page is on another port); anything else is 404."""

    only_name = ""

    def send_head(self) -> Any:
        if urllib.parse.unquote(urllib.parse.urlsplit(self.path).path) != "/" + self.only_name:
            self.send_error(404, "not served")
            return None
        return super().send_head()

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def log_message(self, format: str, *args: Any) -> None:  # stdlib signature
        pass


class FileServer:
    """HTTP server on 127.0.0.1 for one file, in a daemon thread; a context manager."""

    def __init__(self, file: Path, port: int = 0) -> None:
        handler_cls = type("_OneFile", (_CorsFileHandler,), {"only_name": file.name})
        handler = functools.partial(handler_cls, directory=str(file.parent))
        try:
            self._httpd = http.server.ThreadingHTTPServer((HOST, port), handler)
        except OSError as exc:
            raise ViewerError(f"cannot serve {file} on {HOST}:{port}: {exc}") from exc
        self.url = f"http://{HOST}:{self._httpd.server_address[1]}/{urllib.parse.quote(file.name)}"
        self._httpd.daemon_threads = True
        self.port: int = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True,
                                        name="rrd-http")
        self._thread.start()
        self._closed = False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> FileServer:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class ViewerProcess:
    """A running ``rerun`` child (plus the file server it reads from); a context manager.

    Attributes: ``url`` (web viewer page or None), ``grpc_url`` (where a recording stream
    connects, or None), ``pid``.
    """

    def __init__(self, proc: subprocess.Popen[bytes], *, url: str | None = None,
                 grpc_url: str | None = None, file_server: FileServer | None = None) -> None:
        self._proc: subprocess.Popen[bytes] | None = proc
        self.pid = proc.pid
        self.url = url
        self.grpc_url = grpc_url
        self._files = file_server

    def detach(self) -> None:
        """Leave the process running (a native viewer the user keeps open)."""
        self._proc = None

    def close(self) -> None:
        """Stop the process and the file server; safe twice."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
        log = getattr(proc, "_rigtwin_log", None)
        if log is not None:
            log.close()
        if self._files is not None:
            self._files.close()

    def __enter__(self) -> ViewerProcess:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _launch(args: Sequence[str], env: Mapping[str, str] | None) -> subprocess.Popen[bytes]:
    exe = rerun_binary()
    # A file, not a pipe: nobody drains a pipe while the viewer runs for hours.
    log = tempfile.TemporaryFile()  # noqa: SIM115 - lives as long as the process
    try:
        proc = subprocess.Popen([str(exe), *args], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=log,
                                env=dict(env) if env is not None else None)
    except OSError as exc:
        log.close()
        raise ViewerError(f"cannot run {exe}: {exc}") from exc
    proc._rigtwin_log = log  # type: ignore[attr-defined]
    return proc


def viewer_page_url(web_viewer_port: int, data_url: str, renderer: str | None = "webgl") -> str:
    """The web viewer page that opens ``data_url`` (WebGL: the WebGPU path fails on
    software renderers)."""
    q = {"url": data_url}
    if renderer:
        q["renderer"] = renderer
    return f"http://{HOST}:{web_viewer_port}/?{urllib.parse.urlencode(q)}"


def web_viewer_command(rrd_url: str, web_viewer_port: int = 9090) -> list[str]:
    """The command line serving the web viewer for an .rrd at ``rrd_url`` (for messages)."""
    return ["rerun", "--serve-web", "--bind", HOST, "--web-viewer-port", str(web_viewer_port),
            rrd_url]


def serve_rrd(path: str | Path, *, web_viewer_port: int = 0, renderer: str | None = "webgl",
              env: Mapping[str, str] | None = None, timeout_s: float = 20.0) -> ViewerProcess:
    """Serve the .rrd at ``path`` to the web viewer on 127.0.0.1; returns it with ``.url``."""
    rrd = Path(path).resolve()
    if not rrd.is_file():
        raise ViewerError(f"{path}: no such .rrd file")
    files = FileServer(rrd)
    try:
        port = web_viewer_port or free_port()
        data_url = files.url
        proc = _launch([*web_viewer_command(data_url, port)[1:]], env)
        viewer = ViewerProcess(proc, url=viewer_page_url(port, data_url, renderer),
                               file_server=files)
    except BaseException:
        files.close()
        raise
    try:
        _wait_port(port, proc, timeout_s, "rerun web viewer")
    except BaseException:
        viewer.close()
        raise
    return viewer


def start_live_web_viewer(*, grpc_port: int = 0, web_viewer_port: int = 0,
                          renderer: str | None = "webgl", server_memory_limit: str = "512MiB",
                          env: Mapping[str, str] | None = None,
                          timeout_s: float = 20.0) -> ViewerProcess:
    """gRPC proxy + web viewer for a live recording stream, on 127.0.0.1.

    ``server_memory_limit`` bounds what the proxy buffers for late viewers (oldest dropped).
    """
    gport = grpc_port or free_port()
    wport = web_viewer_port or free_port()
    proc = _launch(["--serve-web", "--bind", HOST, "--port", str(gport), "--web-viewer-port",
                    str(wport), "--server-memory-limit", server_memory_limit], env)
    grpc_url = f"rerun+http://{HOST}:{gport}/proxy"
    viewer = ViewerProcess(proc, url=viewer_page_url(wport, grpc_url, renderer),
                           grpc_url=grpc_url)
    try:
        _wait_port(gport, proc, timeout_s, "rerun gRPC proxy")
        _wait_port(wport, proc, timeout_s, "rerun web viewer")
    except BaseException:
        viewer.close()
        raise
    return viewer


def start_native_viewer(*, grpc_port: int = 0, env: Mapping[str, str] | None = None,
                        timeout_s: float = 20.0) -> ViewerProcess:
    """A native viewer window whose SDK server listens on 127.0.0.1 only."""
    gport = grpc_port or free_port()
    proc = _launch(["--bind", HOST, "--port", str(gport), "--expect-data-soon"], env)
    viewer = ViewerProcess(proc, grpc_url=f"rerun+http://{HOST}:{gport}/proxy")
    try:
        _wait_port(gport, proc, timeout_s, "rerun viewer")
    except BaseException:
        viewer.close()
        raise
    return viewer
