"""Screenshot of a recording in the Rerun web viewer, taken by headless Chromium (for docs/ and for
checking what a researcher sees in the default blueprint).

    python scripts/viewer_screenshot.py RECORDING.rrd OUT.png [--wait 60] [--size 1600x900]

Starts ``imap-replay``'s web viewer (``rerun --serve-web`` and the file over HTTP) on free ports, opens it in headless
Chromium with software WebGL (SwiftShader), waits until the viewer has loaded the recording and
drawn it (``--wait`` seconds after navigating: the wasm viewer loads, then the file), captures the page over the DevTools protocol and stops both processes (they are shared
cores' guests). ``--screenshot`` alone would capture the loading screen.

The DevTools protocol is spoken over a minimal WebSocket client (stdlib only), so nothing beyond
Chromium (``apt-get install chromium``) is needed.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path


class WebSocket:
    """The client side of RFC 6455, enough for the DevTools protocol (text frames, no extensions)."""

    def __init__(self, url: str, timeout: float = 120.0):
        assert url.startswith("ws://")
        hostport, _, path = url[5:].partition("/")
        host, _, port = hostport.partition(":")
        self.sock = socket.create_connection((host, int(port or 80)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise ConnectionError(f"websocket handshake failed: {head[:200]!r}")
        self._id = 0

    def _recv_exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("websocket closed")
            buf += chunk
        return buf

    def send(self, text: str) -> None:
        data = text.encode()
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
                                if n < 65536 else bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def recv(self) -> str:
        parts = []
        while True:
            b0, b1 = self._recv_exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._recv_exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._recv_exact(8))[0]
            payload = self._recv_exact(n)
            op = b0 & 0x0F
            if op == 0x8:
                raise ConnectionError("websocket closed by the browser")
            if op in (0x1, 0x0):
                parts.append(payload)
                if b0 & 0x80:
                    return b"".join(parts).decode()

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.recv())
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            urllib.request.urlopen(url, timeout=2).read(1)
            return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"nothing answers at {url} after {timeout:.0f} s")


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recording")
    p.add_argument("out")
    p.add_argument("--wait", type=float, default=60.0, help="seconds to let the viewer load and draw")
    p.add_argument("--size", default="1600x900")
    args = p.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from imap.cli.replay import RecordingServer, viewer_command, web_url

    chrome = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if chrome is None:
        raise SystemExit("viewer_screenshot: no chromium on PATH (apt-get install -y chromium)")
    web_port, grpc_port, cdp_port = free_port(), free_port(), free_port()
    w, h = (int(v) for v in args.size.split("x"))
    viewer = subprocess.Popen(viewer_command(None, web=True, web_port=web_port, grpc_port=grpc_port),
                              start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    server = RecordingServer(args.recording, port=0)
    profile = tempfile.mkdtemp(prefix="imap-chromium-")
    browser = None
    try:
        wait_http(f"http://127.0.0.1:{web_port}/", 60)
        browser = subprocess.Popen(
            [chrome, "--headless", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--disable-gpu-sandbox", f"--remote-debugging-port={cdp_port}",
             f"--user-data-dir={profile}", f"--window-size={w},{h}", "--hide-scrollbars", "about:blank"],
            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_http(f"http://127.0.0.1:{cdp_port}/json/version", 60)
        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{cdp_port}/json", timeout=5).read())
        page = next(t for t in targets if t.get("type") == "page")
        ws = WebSocket(page["webSocketDebuggerUrl"])
        ws.call("Page.enable")
        ws.call("Emulation.setDeviceMetricsOverride", width=w, height=h, deviceScaleFactor=1, mobile=False)
        url = web_url(web_port, server.url)
        ws.call("Page.navigate", url=url)
        t0 = time.time()
        while time.time() - t0 < args.wait:  # a real wait: the wasm viewer loads, then streams the file
            time.sleep(2)
        shot = ws.call("Page.captureScreenshot", format="png")
        Path(args.out).write_bytes(base64.b64decode(shot["data"]))
        print(f"wrote {args.out} ({w}x{h}) of {url} after {args.wait:.0f} s")
    finally:
        if browser is not None:
            stop(browser)
        stop(viewer)
        server.close()
        shutil.rmtree(profile, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
