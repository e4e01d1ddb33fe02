"""Pictures of a page in headless Chromium: for checking that the viewer draws, and for documentation images.

    path = find_chromium()                      # None where no Chromium is installed
    png = screenshot_live(url, ready=lambda: app.clients() > 0)     # a live page (DevTools protocol)
    png = screenshot_file("view.html")                               # a page that draws on load

Chromium runs with a fresh profile, no sandbox, software WebGL (SwiftShader) and no network beyond the page's own
address; the process is stopped and its profile deleted before these return.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request
from typing import Callable

NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-proxy-server",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--hide-scrollbars", "--mute-audio")


def find_chromium() -> str | None:
    """The Chromium (or Chrome) executable on PATH, or None."""
    for name in NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _chromium(chromium: str | None) -> str:
    path = chromium or find_chromium()
    if path is None:
        raise FileNotFoundError("no Chromium found (looked for " + ", ".join(NAMES) + ")")
    return path


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


def screenshot_file(path_or_url: str, width: int = 1280, height: int = 800, wait_ms: int = 4000,
                    chromium: str | None = None, timeout: float = 120.0) -> bytes:
    """PNG bytes of a page that draws without a server (a file path or URL), `wait_ms` after it loads."""
    url = path_or_url if "://" in path_or_url else "file://" + os.path.abspath(path_or_url)
    with tempfile.TemporaryDirectory(prefix="gp3-chromium-") as tmp:
        out = os.path.join(tmp, "shot.png")
        cmd = [_chromium(chromium), *FLAGS, f"--user-data-dir={os.path.join(tmp, 'profile')}",
               f"--window-size={width},{height}", f"--virtual-time-budget={wait_ms}", f"--screenshot={out}", url]
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=timeout, check=False)
        if not os.path.exists(out):
            raise RuntimeError(f"Chromium wrote no screenshot of {url}")
        with open(out, "rb") as f:
            return f.read()


def _devtools_port(profile: str, proc: subprocess.Popen, deadline: float) -> int:
    marker = os.path.join(profile, "DevToolsActivePort")
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"Chromium exited with status {proc.returncode} before it listened")
        if os.path.exists(marker):
            with open(marker) as f:
                first = f.readline().strip()
            if first.isdigit():
                return int(first)
        time.sleep(0.1)
    raise TimeoutError("Chromium did not open its DevTools port in time")


def screenshot_live(url: str, ready: Callable[[], bool] | None = None, width: int = 1280, height: int = 800,
                    settle_s: float = 4.0, timeout: float = 120.0, chromium: str | None = None,
                    until: Callable[[bytes], bool] | None = None, script: str | None = None) -> bytes:
    """PNG bytes of a live page (one that keeps a connection open, as the viser client does): load `url`, wait
    until `ready()` holds (polled), then `settle_s` more seconds, run `script` (JavaScript) in the page if given,
    and capture the window; with `until`, capture again every second until `until(png)` holds. TimeoutError
    when `ready` or `until` never holds within `timeout` seconds. Needs the `websockets` package (viser brings
    it)."""
    from websockets.sync.client import connect  # an optional dependency (viser brings it)

    deadline = time.monotonic() + timeout
    with tempfile.TemporaryDirectory(prefix="gp3-chromium-") as tmp:
        profile = os.path.join(tmp, "profile")
        cmd = [_chromium(chromium), *FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
               "--remote-debugging-port=0", "--remote-allow-origins=*", "about:blank"]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            port = _devtools_port(profile, proc, deadline)
            opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
            with opener.open(f"http://127.0.0.1:{port}/json/list", timeout=30) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            if not pages:
                raise RuntimeError("Chromium opened no page")
            with connect(pages[0]["webSocketDebuggerUrl"], max_size=None, proxy=None,
                         open_timeout=30) as ws:
                ids = iter(range(1, 1 << 30))

                def call(method: str, **params) -> dict:
                    n = next(ids)
                    ws.send(json.dumps({"id": n, "method": method, "params": params}))
                    while True:
                        msg = json.loads(ws.recv(timeout=max(deadline - time.monotonic(), 1.0)))
                        if msg.get("id") == n:
                            if "error" in msg:
                                raise RuntimeError(f"{method}: {msg['error']}")
                            return msg.get("result", {})

                call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                     mobile=False)
                call("Page.navigate", url=url)
                while ready is not None and not ready():
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"the page at {url} did not become ready in {timeout:.0f} s")
                    time.sleep(0.2)
                time.sleep(settle_s)
                if script:
                    call("Runtime.evaluate", expression=script)
                png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
                while until is not None and not until(png):
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"the page at {url} did not draw what was awaited in {timeout:.0f} s")
                    time.sleep(1.0)
                    png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
            return png
        finally:
            _stop(proc)
