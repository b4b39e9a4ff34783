"""Screenshot of the Rerun web viewer in headless Chromium (DevTools protocol, stdlib only).

Run `python tools/browser_screenshot.py [docs/viewer.png]` to regenerate the README screenshot: it
starts `graspmap demo --serve`, waits for the session to end, then shoots the viewer.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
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

import numpy as np

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
)
WINDOW = (1400, 900)


def find_chromium() -> str | None:
    """Path of a Chromium binary, or None."""
    for name in ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


# ---------------------------------------------------------------------------- minimal websocket
class DevTools:
    """A blocking DevTools-protocol client over one websocket (RFC 6455 text frames)."""

    def __init__(self, ws_url: str, timeout_s: float = 30.0) -> None:
        m = re.match(r"ws://([^/:]+):(\d+)(/.*)", ws_url)
        if not m:
            raise ValueError(f"DevTools url {ws_url!r}, expected ws://host:port/path")
        host, port, path = m.group(1), int(m.group(2)), m.group(3)
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                f"Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("DevTools closed the websocket handshake")
            head += chunk
        head, self._buf = head.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"DevTools handshake failed: {head[:200]!r}")
        self._id = 0

    def _recv_exact(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("DevTools websocket closed")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _send(self, text: str) -> None:
        data = text.encode()
        n = len(data)
        if n < 126:
            header = struct.pack("!BB", 0x81, 0x80 | n)
        elif n < 1 << 16:
            header = struct.pack("!BBH", 0x81, 0x80 | 126, n)
        else:
            header = struct.pack("!BBQ", 0x81, 0x80 | 127, n)
        mask = os.urandom(4)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        self.sock.sendall(header + mask + masked)

    def _recv_message(self) -> str:
        parts: list[bytes] = []
        while True:
            b0, b1 = self._recv_exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack("!H", self._recv_exact(2))[0]
            elif n == 127:
                n = struct.unpack("!Q", self._recv_exact(8))[0]
            payload = self._recv_exact(n)
            opcode = b0 & 0x0F
            if opcode == 0x8:
                raise ConnectionError("DevTools closed the websocket")
            if opcode in (0x9, 0xA):  # ping/pong: ignore
                continue
            parts.append(payload)
            if b0 & 0x80:
                return b"".join(parts).decode()

    def call(self, method: str, **params: object) -> dict:
        """Send a command and return its result (events in between are skipped)."""
        self._id += 1
        my_id = self._id
        self._send(json.dumps({"id": my_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self._recv_message())
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise RuntimeError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})

    def close(self) -> None:
        self.sock.close()


# ---------------------------------------------------------------------------- PNG and pixels
def decode_png(data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of PNG bytes (Pillow comes with rerun-sdk)."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"))


def voxel_mask(rgb: np.ndarray) -> np.ndarray:
    """(H, W) bool: warm, saturated pixels (the occupied-cell colour ramp, yellow to dark red).

    Nothing else in graspmap's scene is warm (fingers are cool hues, the workspace is grey), and
    the viewer's own UI is grey with blue accents.
    """
    r, g, b = (rgb[..., i].astype(np.int32) for i in range(3))
    return (r >= 110) & (r - b >= 80) & (g <= r) & (r - g >= 20)


def world_view(rgb: np.ndarray) -> np.ndarray:
    """The part of the screenshot where the default blueprint puts the world 3D view (left, top)."""
    h, w = rgb.shape[:2]
    return rgb[int(0.06 * h) : int(0.70 * h), int(0.02 * w) : int(0.58 * w)]


# ---------------------------------------------------------------------------- the browser
class Chromium:
    """Headless Chromium with a fresh profile and a DevTools port; a context manager."""

    def __init__(self, url: str, binary: str | None = None) -> None:
        self.binary = binary or find_chromium()
        if self.binary is None:
            raise FileNotFoundError("chromium not found (apt-get install -y chromium)")
        self.profile = tempfile.mkdtemp(prefix="graspmap-chromium-")
        self.proc = subprocess.Popen(
            [
                self.binary,
                *CHROMIUM_FLAGS,
                f"--user-data-dir={self.profile}",
                "--remote-debugging-port=0",
                "--remote-allow-origins=*",
                f"--window-size={WINDOW[0]},{WINDOW[1]}",
                url,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.log: list[str] = []
        port = None
        deadline = time.monotonic() + 30
        assert self.proc.stderr is not None
        while time.monotonic() < deadline and port is None:
            line = self.proc.stderr.readline()
            if not line:
                break
            self.log.append(line)
            m = re.search(r"DevTools listening on ws://[^:]+:(\d+)/", line)
            if m:
                port = int(m.group(1))
        if port is None:
            self.close()
            raise RuntimeError("chromium did not start: " + "".join(self.log[-20:]))
        self.port = port
        page = None
        while page is None and time.monotonic() < deadline:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            page = pages[0] if pages else None
        if page is None:
            self.close()
            raise RuntimeError("chromium has no page target")
        self.devtools = DevTools(page["webSocketDebuggerUrl"])

    def screenshot(self) -> bytes:
        """PNG bytes of the page as rendered now."""
        res = self.devtools.call("Page.captureScreenshot", format="png")
        return base64.b64decode(res["data"])

    def close(self) -> None:
        """Stop the browser and delete its profile."""
        try:
            if getattr(self, "devtools", None) is not None:
                self.devtools.close()
        finally:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
            shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_for_voxels(
    url: str, *, timeout_s: float = 120.0, min_pixels: int = 300, settle_shots: int = 2
) -> tuple[bytes, int, int]:
    """Load `url`, screenshot every 2 s until the world view shows voxels and stops changing.

    Returns (png, voxel pixels in the world view, voxel pixels in the first screenshot). Raises
    TimeoutError (with the last counts) when the voxels never appear.
    """
    with Chromium(url) as browser:
        deadline = time.monotonic() + timeout_s
        first = None
        last_count, stable = -1, 0
        png = b""
        while time.monotonic() < deadline:
            png = browser.screenshot()
            count = int(voxel_mask(world_view(decode_png(png))).sum())
            if first is None:
                first = count
            if count >= min_pixels:
                stable = stable + 1 if abs(count - last_count) <= max(20, count // 50) else 0
                if stable >= settle_shots:
                    return png, count, first
            last_count = count
            time.sleep(2.0)  # polling the browser for a rendered frame, not a test sleep
        raise TimeoutError(
            f"the viewer showed {last_count} voxel pixels after {timeout_s:.0f} s "
            f"(need {min_pixels}); chromium log: {''.join(browser.log[-10:])}"
        )


# ---------------------------------------------------------------------------- the demo server
def start_demo_server(workdir: Path, extra: tuple[str, ...] = ()) -> tuple[subprocess.Popen, str]:
    """`graspmap demo --serve` in a subprocess; returns it and the web viewer URL once the session
    has ended (the process keeps serving until SIGINT)."""
    grpc, web = _free_port(), _free_port()
    cmd = [
        sys.executable,
        "-m",
        "app",
        "demo",
        "--seconds",
        "90",
        "--speed",
        "10",
        "--serve",
        "--grpc-port",
        str(grpc),
        "--web-port",
        str(web),
        "--record",
        str(workdir / "session"),
        "--no-progress",
        *extra,
    ]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    url = None
    deadline = time.monotonic() + 120
    assert proc.stderr is not None
    lines = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"web viewer: (\S+)", line)
        if m:
            url = m.group(1)
        if "still serving" in line:
            assert url is not None
            return proc, url
    proc.kill()
    raise RuntimeError("graspmap demo --serve did not reach the serving state:\n" + "".join(lines))


def stop(proc: subprocess.Popen) -> int:
    """SIGINT the demo (as Ctrl-C) and wait for it."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main(argv: list[str] | None = None) -> int:
    """Regenerate the viewer screenshot (default docs/viewer.png)."""
    args = argv if argv is not None else sys.argv[1:]
    out = Path(args[0]) if args else Path(__file__).resolve().parents[1] / "docs" / "viewer.png"
    with tempfile.TemporaryDirectory(prefix="graspmap-shot-") as tmp:
        proc, url = start_demo_server(Path(tmp))
        try:
            png, count, _ = wait_for_voxels(url)
        finally:
            stop(proc)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(png)
    print(f"wrote {out} ({count} voxel pixels in the world view)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
