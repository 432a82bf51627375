"""Headless Chromium driven over the DevTools protocol on a pipe, for screenshot tests.

``--remote-debugging-pipe`` makes Chromium read DevTools commands on fd 3 and answer on
fd 4 (JSON, each message ended by NUL), so no port is opened and nothing but the
standard library is needed. Every wait is bounded; the browser runs in a session of its
own and :meth:`Chromium.close` ends that process group (the browser and its renderer,
GPU and zygote children) by its id.
"""

import base64
import contextlib
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import time

import cv2
import numpy as np

__all__ = ["Chromium", "find_chromium"]

_BINARIES = ("chromium", "chromium-browser", "google-chrome")
# Software WebGL (SwiftShader) for a machine without a GPU; no first-run, sync or update
# traffic: the page under test is the only thing the browser loads.
_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-domain-reliability",
    "--disable-extensions",
    "--disable-sync",
    "--remote-debugging-pipe",
)


def find_chromium():
    """Return the path of a Chromium binary, or None."""
    for name in _BINARIES:
        path = shutil.which(name)
        if path:
            return path
    return None


class Chromium:
    """One headless browser showing ``url``.

    Args:
        binary: The Chromium executable.
        url: The page to open.
        profile_dir: A fresh folder for the browser's profile.
        size: Window width and height in px.
    """

    def __init__(self, binary, url, profile_dir, size=(1280, 800)):
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()
        # Copies above fd 10, so that placing them at 3 and 4 in the child cannot clobber.
        high = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in (to_child_r, from_child_w)]

        def place_pipes():
            os.dup2(high[0], 3)
            os.dup2(high[1], 4)

        self.proc = subprocess.Popen(
            [
                binary,
                *_FLAGS,
                f"--window-size={size[0]},{size[1]}",
                f"--user-data-dir={profile_dir}",
                url,
            ],
            preexec_fn=place_pipes,
            close_fds=False,
            start_new_session=True,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for fd in (to_child_r, from_child_w, *high):
            os.close(fd)
        self._buffer = b""
        self._id = 0
        self._session = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """End the browser's process group and close the pipes."""
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
            except ProcessLookupError:
                pass
        for fd in (self._to_child, self._from_child):
            with contextlib.suppress(OSError):
                os.close(fd)

    def call(self, method, params=None, timeout_s=20.0):
        """Send one DevTools command and return its result.

        Raises:
            TimeoutError: If no answer comes within ``timeout_s``.
            RuntimeError: If the browser answers with an error or exits.
        """
        self._id += 1
        message = {"id": self._id, "method": method, "params": params or {}}
        if self._session is not None:
            message["sessionId"] = self._session
        os.write(self._to_child, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            while b"\0" not in self._buffer:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"chromium: no answer to {method} in {timeout_s} s")
                ready, _, _ = select.select([self._from_child], [], [], left)
                if ready:
                    chunk = os.read(self._from_child, 1 << 20)
                    if not chunk:
                        raise RuntimeError(f"chromium exited (status {self.proc.poll()})")
                    self._buffer += chunk
            raw, self._buffer = self._buffer.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") != self._id:
                continue  # an event
            if "error" in reply:
                raise RuntimeError(f"chromium: {method}: {reply['error']}")
            return reply["result"]

    def attach(self):
        """Attach to the page opened at start (later calls go to it)."""
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        self._session = self.call(
            "Target.attachToTarget", {"targetId": page["targetId"], "flatten": True}
        )["sessionId"]

    def screenshot(self):
        """Return the page as a BGR image, shape (H, W, 3)."""
        data = base64.b64decode(self.call("Page.captureScreenshot", {"format": "png"})["data"])
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
