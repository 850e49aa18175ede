"""Headless Chromium driven over the DevTools protocol, for looking at the web viewer in tests.

A stdlib-only websocket client (RFC 6455: client handshake, masked text frames out, text and
continuation frames in) is all the protocol needs; no extra package. Chromium picks its own
debugging port and writes it to ``DevToolsActivePort`` in the fresh profile folder.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import struct
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path
from types import TracebackType
from typing import Any

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
# Verified with Debian chromium on SwiftShader (software WebGL2); see issue 4.
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-default-apps", "--mute-audio", "--hide-scrollbars")


def find_chromium() -> str | None:
    for c in CHROMIUM_CANDIDATES:
        if os.access(c, os.X_OK):
            return c
    return shutil.which("chromium")


#: longest wait for one DevTools reply before the test gives up (a hang guard)
REPLY_GUARD_S = 120.0


class WebSocket:
    """Just enough of a websocket client for the DevTools protocol."""

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        u = urllib.parse.urlsplit(url)
        if u.scheme != "ws" or u.hostname is None or u.port is None:
            raise ValueError(f"unsupported websocket url {url!r}")
        self._sock = socket.create_connection((u.hostname, u.port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        req = (f"GET {u.path or '/'} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\n"
               "Upgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n")
        self._sock.sendall(req.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self._sock.recv(4096)
            if not chunk:
                raise ConnectionError("websocket handshake: connection closed")
            head += chunk
        status, _, rest = head.partition(b"\r\n\r\n")
        if b" 101 " not in status.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"websocket handshake refused: {status[:200]!r}")
        self._buf = rest

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self._sock.recv(max(65536, n - len(self._buf)))
            if not chunk:
                raise ConnectionError("websocket closed")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def send_text(self, text: str) -> None:
        payload = text.encode()
        n = len(payload)
        if n < 126:
            head = struct.pack("!BB", 0x81, 0x80 | n)
        elif n < 1 << 16:
            head = struct.pack("!BBH", 0x81, 0x80 | 126, n)
        else:
            head = struct.pack("!BBQ", 0x81, 0x80 | 127, n)
        mask = os.urandom(4)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self._sock.sendall(head + mask + masked)

    def recv_text(self) -> str:
        parts: list[bytes] = []
        while True:
            b0, b1 = self._read(2)
            op, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack("!H", self._read(2))
            elif n == 127:
                (n,) = struct.unpack("!Q", self._read(8))
            mask = self._read(4) if b1 & 0x80 else None
            data = self._read(n)
            if mask:
                data = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
            if op == 0x8:
                raise ConnectionError("websocket closed by peer")
            if op == 0x9:  # ping: answer is optional for DevTools; ignore
                continue
            if op in (0x1, 0x0, 0x2):
                parts.append(data)
                if b0 & 0x80:
                    return b"".join(parts).decode()

    def close(self) -> None:
        self._sock.close()


class Chromium:
    """A headless Chromium with one page, driven over DevTools; a context manager."""

    def __init__(self, exe: str, profile_dir: Path, width: int = 1600, height: int = 1000,
                 timeout_s: float = 20.0) -> None:
        self.width, self.height = width, height
        profile_dir.mkdir(parents=True, exist_ok=True)
        self._log = open(profile_dir.parent / "chromium.log", "wb")  # noqa: SIM115
        self._proc: subprocess.Popen[bytes] | None = subprocess.Popen(
            [exe, *FLAGS, f"--user-data-dir={profile_dir}", f"--window-size={width},{height}",
             "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
             "about:blank"],
            stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log)
        self._ws: WebSocket | None = None
        self._next_id = 0
        self.console_errors: list[str] = []
        self._events: list[str] = []
        try:
            port = self._devtools_port(profile_dir / "DevToolsActivePort", timeout_s)
            # each DevTools reply waits on the page's work (the viewer's wasm): a hang guard,
            # not a figure; at load 10 on 2 cores a reply took more than the old 10 s
            self._ws = WebSocket(self._page_ws_url(port, timeout_s), timeout_s=REPLY_GUARD_S)
            self.call("Page.enable")
            self.call("Runtime.enable")
            self.call("Emulation.setDeviceMetricsOverride",
                      width=width, height=height, deviceScaleFactor=1, mobile=False)
        except BaseException:
            self.close()
            raise

    def _devtools_port(self, path: Path, timeout_s: float) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._proc is not None and self._proc.poll() is not None:
                raise RuntimeError(f"chromium exited with code {self._proc.returncode}")
            try:
                first = path.read_text().splitlines()[0]
                return int(first)
            except (OSError, IndexError, ValueError):
                time.sleep(0.05)
        raise TimeoutError("chromium wrote no DevToolsActivePort")

    @staticmethod
    def _page_ws_url(port: int, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                targets = json.load(r)
            for t in targets:
                if t.get("type") == "page":
                    url: str = t["webSocketDebuggerUrl"]
                    return url
            time.sleep(0.1)
        raise TimeoutError("chromium has no page target")

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """Send a DevTools command and return its result (events in between are kept)."""
        assert self._ws is not None
        self._next_id += 1
        mid = self._next_id
        self._ws.send_text(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = self._next_message()
            if msg.get("id") == mid:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                result: dict[str, Any] = msg.get("result", {})
                return result

    def _next_message(self) -> dict[str, Any]:
        assert self._ws is not None
        msg: dict[str, Any] = json.loads(self._ws.recv_text())
        if msg.get("method") == "Runtime.exceptionThrown":
            self.console_errors.append(json.dumps(msg["params"])[:500])
        elif "method" in msg and len(self._events) < 10_000:
            self._events.append(msg["method"])
        return msg

    def wait_event(self, method: str, timeout_s: float) -> None:
        """Block until the page reports ``method`` (e.g. Page.loadEventFired)."""
        deadline = time.monotonic() + timeout_s
        while method not in self._events:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {method} within {timeout_s:.0f} s")
            self._next_message()
        self._events.remove(method)

    def navigate(self, url: str, timeout_s: float = 30.0) -> None:
        """Open ``url`` and wait for its load event (screenshots fail during the commit)."""
        self._events.clear()
        self.call("Page.navigate", url=url)
        self.wait_event("Page.loadEventFired", timeout_s)

    def screenshot_png(self) -> bytes:
        res = self.call("Page.captureScreenshot", format="png")
        return base64.b64decode(res["data"])

    def close(self) -> None:
        if self._ws is not None:
            self._ws.close()
            self._ws = None
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        if not self._log.closed:
            self._log.close()

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
