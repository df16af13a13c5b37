"""Open a page in headless Chromium and record what a user's browser would do with it: a
screenshot, every console error and uncaught exception, every request it makes.

Chromium is driven over its DevTools protocol on a pipe (``--remote-debugging-pipe``: commands
in on fd 3, answers and events out on fd 4, each message JSON ending in a NUL byte; Chrome
DevTools Protocol, https://chromedevtools.github.io/devtools-protocol/), so no port, no Python
dependency. Every wait is under a deadline."""

from __future__ import annotations

import base64
import contextlib
import fcntl
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Debian's package installs /usr/bin/chromium
CHROMIUM = shutil.which("chromium")

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--hide-scrollbars", "--mute-audio")


@dataclass
class PageVisit:
    """What happened while the page loaded."""

    screenshot_png: bytes = b""
    console_errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    loaded: bool = False


class _Pipe:
    def __init__(self, to_browser: int, from_browser: int) -> None:
        self._out = to_browser
        self._in = from_browser
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict[str, Any]] = []

    def send(self, method: str, params: dict[str, Any] | None = None,
             session: str | None = None) -> int:
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method,
                                   "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        os.write(self._out, json.dumps(message).encode() + b"\0")
        return self._next_id

    def _read_one(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("chromium did not answer in time")
            ready, _, _ = select.select([self._in], [], [], left)
            if ready:
                chunk = os.read(self._in, 1 << 20)
                if not chunk:
                    raise EOFError("chromium closed its DevTools pipe")
                self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        message: dict[str, Any] = json.loads(raw)
        return message

    def call(self, method: str, params: dict[str, Any] | None = None,
             session: str | None = None, timeout_s: float = 30.0) -> dict[str, Any]:
        """Send and wait for the answer, keeping the events that arrive meanwhile."""
        wanted = self.send(method, params, session)
        deadline = time.monotonic() + timeout_s
        while True:
            message = self._read_one(deadline)
            if message.get("id") == wanted:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                result: dict[str, Any] = message.get("result", {})
                return result
            if "method" in message:
                self.events.append(message)

    def wait_event(self, method: str, timeout_s: float) -> dict[str, Any] | None:
        for event in self.events:
            if event["method"] == method:
                return event
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                message = self._read_one(deadline)
            except TimeoutError:
                return None
            if "method" in message:
                self.events.append(message)
                if message["method"] == method:
                    return message


_LAUNCHER = (
    "import os, sys\n"
    "r, w = int(sys.argv[1]), int(sys.argv[2])\n"
    "os.dup2(r, 3); os.dup2(w, 4); os.close(r); os.close(w)\n"
    "os.execv(sys.argv[3], sys.argv[3:])\n")


def _high(fds: tuple[int, int]) -> tuple[int, int]:
    """The pipe's ends moved to fds >= 10, so that putting them on 3 and 4 in the child
    cannot close one with the other."""
    out = tuple(fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in fds)
    for fd in fds:
        os.close(fd)
    return out[0], out[1]


def visit(url: str, width: int = 1200, height: int = 1600, timeout_s: float = 60.0
          ) -> PageVisit:
    """Load `url` in a fresh headless Chromium (its own temporary profile) and record it."""
    if CHROMIUM is None:
        raise FileNotFoundError("chromium is not installed")
    to_child_r, to_child_w = _high(os.pipe())
    from_child_r, from_child_w = _high(os.pipe())
    profile = tempfile.mkdtemp(prefix="chromium-profile-")

    args = [*FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
            "--remote-debugging-pipe", "about:blank"]

    # a two-line launcher puts the pipe's ends on fds 3 and 4, where chromium reads and writes
    # its DevTools messages, and execs it (no preexec_fn: not safe with threads)
    proc = subprocess.Popen(
        [sys.executable, "-c", _LAUNCHER, str(to_child_r), str(from_child_w), CHROMIUM, *args],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        pass_fds=(to_child_r, from_child_w))
    os.close(to_child_r)
    os.close(from_child_w)
    pipe = _Pipe(to_child_w, from_child_r)
    result = PageVisit()
    try:
        target = pipe.call("Target.createTarget", {"url": "about:blank"},
                           timeout_s=timeout_s)["targetId"]
        session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True}
                            )["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            pipe.call(f"{domain}.enable", session=session)
        pipe.call("Emulation.setDeviceMetricsOverride",
                  {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
                  session=session)
        pipe.call("Page.navigate", {"url": url}, session=session, timeout_s=timeout_s)
        result.loaded = pipe.wait_event("Page.loadEventFired", timeout_s) is not None
        shot = pipe.call("Page.captureScreenshot", {"format": "png"}, session=session,
                         timeout_s=timeout_s)
        result.screenshot_png = base64.b64decode(shot["data"])
        for event in pipe.events:
            method, params = event["method"], event.get("params", {})
            if method == "Network.requestWillBeSent":
                result.requests.append(params["request"]["url"])
            elif method == "Runtime.exceptionThrown":
                result.console_errors.append(str(params["exceptionDetails"].get("text")))
            elif method == "Runtime.consoleAPICalled" and params.get("type") == "error":
                result.console_errors.append(json.dumps(params.get("args")))
            elif method == "Log.entryAdded" and params["entry"]["level"] == "error":
                result.console_errors.append(params["entry"]["text"])
        with contextlib.suppress(EOFError, TimeoutError, RuntimeError):
            pipe.call("Browser.close", timeout_s=10.0)
    finally:
        os.close(to_child_w)
        os.close(from_child_r)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        shutil.rmtree(profile, ignore_errors=True)
    return result


def png_size_and_spread(data: bytes) -> tuple[int, int, float]:
    """(width, height, standard deviation of the grey levels) of a PNG: 0 spread is blank."""
    import io

    import numpy as np
    from matplotlib import image

    pixels = np.asarray(image.imread(io.BytesIO(data), format="png"), float)
    grey = pixels[..., :3].mean(axis=-1) if pixels.ndim == 3 else pixels
    return int(pixels.shape[1]), int(pixels.shape[0]), float(grey.std())


def file_url(path: Path) -> str:
    return path.resolve().as_uri()
