"""Cameras: frames with a timestamp, from OpenCV devices, video files, image folders or code.

Every camera has ``open()``/``close()``, is a context manager, and ``read()`` returns
``(frame_bgr, t_s)`` (uint8, shape (height_px, width_px, 3); t_s on the monotonic clock or
the source's own clock) or raises :class:`CameraError`. :class:`StallDetector` turns the
time since the last good frame into a camera-health flag.

- :class:`OpenCVCamera`: a device index (``"0"``) or a video file, through
  ``cv2.VideoCapture``; a file is played at ``camera.fps``.
- :class:`FolderCamera`: a folder of PNG/JPEG images, read in name order and looped
  (recorded frames replayed through the real pipeline), at ``camera.fps``.
- :class:`SourceCamera`: any object with ``read() -> (frame_bgr, t_s)``, for example the
  simulator's ``SimFrameSource``.
- :class:`SimSocketCamera` (``camera.source = "sim"``): this robot's frames from the
  simulated fleet (``cvarl sim fleet``) over a Unix socket.

:func:`open_camera` picks one from ``camera.source``. A camera that will not open is
tried again every :data:`REOPEN_S` by whoever reads it (the agent's loop, its frame
grabber), so a robot whose camera is not there at start runs, stopped, and says why.

The fleet's frame protocol (``sim/fleet.py`` serves it) is
:mod:`cvarl.shared.frame_socket`'s. In lockstep the fleet steps the
world only when every robot has asked for its next frame (so after each has sent the
command of the last one); in real time it steps at the control rate and answers each ask
with the next frame rendered. The camera is read on the control loop's thread (no frame
grabber), so a frame is asked for only once the last one was acted on.
"""

from __future__ import annotations

import abc
import logging
import socket
import threading
import time
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from cvarl.onboard.config import CameraConfig
from cvarl.shared.errors import CvarlError
from cvarl.shared.frame_socket import FRAME_HEADER, FRAME_REQUEST

__all__ = [
    "REOPEN_S",
    "Camera",
    "CameraError",
    "FolderCamera",
    "FrameGrabber",
    "FrameSource",
    "OpenCVCamera",
    "SimSocketCamera",
    "SourceCamera",
    "StallDetector",
    "open_camera",
]

logger = logging.getLogger(__name__)

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
#: How long a camera that would not open waits before it is tried again.
REOPEN_S = 1.0


class CameraError(CvarlError, OSError):
    """A camera could not be opened or gave no frame."""


class FrameSource(Protocol):
    """Anything that serves frames: ``read() -> (frame_bgr, t_s)``."""

    def read(self) -> tuple[NDArray[np.uint8], float]:
        """Return the next frame and its time in seconds."""
        ...


class Camera(abc.ABC):
    """Base of the cameras: open/close, context manager, size check on every frame.

    Args:
        config: Size and rate.
    """

    #: Recorded sources (files, folders) are paced at ``config.fps``; devices pace themselves.
    paced = False

    def __init__(self, config: CameraConfig) -> None:
        self.config = config
        self._open = False
        self._next_s = 0.0

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config.source!r})"

    @property
    def is_open(self) -> bool:
        """Whether :meth:`open` succeeded (and :meth:`close` has not been called since)."""
        return self._open

    def open(self) -> Camera:
        """Open the device; idempotent."""
        if not self._open:
            self._open_device()
            self._open = True
        return self

    def close(self) -> None:
        """Release the device; idempotent."""
        if self._open:
            self._close_device()
            self._open = False

    def __enter__(self) -> Camera:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def read(self) -> tuple[NDArray[np.uint8], float]:
        """Return the next frame (resized to the configured size) and its time.

        Raises:
            CameraError: If the camera is closed or gives no frame.
        """
        if not self._open:
            raise CameraError(f"{self}: read on a closed camera; call open() first")
        if self.paced:
            self._pace()
        frame, t_s = self._read_frame()
        size = (self.config.width_px, self.config.height_px)
        if frame.ndim == 2:
            frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        if (frame.shape[1], frame.shape[0]) != size:
            frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
        return frame, t_s

    def _pace(self) -> None:
        now = time.monotonic()
        if self._next_s > now:
            time.sleep(self._next_s - now)
            now = self._next_s
        self._next_s = max(self._next_s + 1.0 / self.config.fps, now)

    def _open_device(self) -> None:  # noqa: B027 (an optional hook, empty by default)
        """Open the underlying device; sources that need no set-up keep this no-op."""

    def _close_device(self) -> None:  # noqa: B027 (an optional hook, empty by default)
        """Close the underlying device; sources that hold nothing keep this no-op."""

    @abc.abstractmethod
    def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        """Read the next frame from the device and its capture time in seconds."""


class OpenCVCamera(Camera):
    """A V4L2 device index or a video file through ``cv2.VideoCapture``."""

    def _open_device(self) -> None:
        source = self.config.source
        target: int | str = int(source) if source.isdigit() else source
        self._cap = cv2.VideoCapture(target)
        if not self._cap.isOpened():
            raise CameraError(
                f"{self}: cannot open; check the device index or path (ls /dev/video*)"
            )
        self.paced = not isinstance(target, int)
        if isinstance(target, int):
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.config.width_px)
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.config.height_px)
            self._cap.set(cv2.CAP_PROP_FPS, self.config.fps)

    def _close_device(self) -> None:
        self._cap.release()

    def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        ok, frame = self._cap.read()
        if not ok or frame is None:
            raise CameraError(f"{self}: no frame (end of file or device gone)")
        return frame, time.monotonic()


class FolderCamera(Camera):
    """A folder of images read in name order, looped forever, at ``config.fps``."""

    paced = True

    def _open_device(self) -> None:
        folder = Path(self.config.source)
        self._paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
        if not self._paths:
            raise CameraError(f"{self}: no {'/'.join(_IMAGE_SUFFIXES)} images in {folder}")
        self._next = 0

    def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        path = self._paths[self._next]
        self._next = (self._next + 1) % len(self._paths)
        frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if frame is None:
            raise CameraError(f"{self}: cannot decode {path}")
        return frame, time.monotonic()


class SourceCamera(Camera):
    """Frames from an object with ``read() -> (frame_bgr, t_s)`` (the simulator's renderer).

    Args:
        source: The frame source.
        config: Size and rate.
    """

    def __init__(self, source: FrameSource, config: CameraConfig) -> None:
        super().__init__(config)
        self.source = source

    def __repr__(self) -> str:
        return f"SourceCamera({type(self.source).__name__})"

    def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        try:
            return self.source.read()
        except (OSError, RuntimeError, ValueError) as err:
            raise CameraError(f"{self}: frame source failed: {err}") from err


class SimSocketCamera(Camera):
    """This robot's camera in the simulated fleet, over the fleet's Unix socket.

    Args:
        config: Size, rate, stall timeout and ``sim_socket``.
    """

    def __init__(self, config: CameraConfig) -> None:
        super().__init__(config)
        self._sock: socket.socket | None = None

    def __repr__(self) -> str:
        return f"SimSocketCamera({self.config.sim_socket!r})"

    def _open_device(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.connect(self.config.sim_socket)
        except OSError as err:
            sock.close()
            raise CameraError(
                f"{self}: cannot connect ({err}); is 'cvarl sim fleet' running and serving "
                "this robot?"
            ) from err
        sock.settimeout(self.config.stall_timeout_ms / 1000.0)
        self._sock = sock

    def _close_device(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _recv(self, size: int) -> bytes:
        assert self._sock is not None
        chunks, left = [], size
        while left:
            chunk = self._sock.recv(min(left, 1 << 20))
            if not chunk:
                raise CameraError(f"{self}: the fleet closed the socket")
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)

    def _read_frame(self) -> tuple[NDArray[np.uint8], float]:
        if self._sock is None:
            raise CameraError(f"{self}: not connected")
        try:
            self._sock.sendall(FRAME_REQUEST)
            t_s, height, width, channels = FRAME_HEADER.unpack(self._recv(FRAME_HEADER.size))
            data = self._recv(height * width * channels)
        except TimeoutError as err:
            # The frame asked for may still come: reconnect so that it is not read as the
            # answer to the next ask.
            self._close_device()
            self._open_device()
            raise CameraError(f"{self}: no frame within the stall timeout") from err
        except OSError as err:
            raise CameraError(f"{self}: {err}") from err
        frame = np.frombuffer(data, dtype=np.uint8).reshape(height, width, channels)
        return frame, t_s


def open_camera(config: CameraConfig) -> Camera:
    """Return the (unopened) camera for ``config.source``: sim, a folder, a device or a file."""
    source = config.source
    if source == "sim":
        return SimSocketCamera(config)
    if not source.isdigit() and Path(source).is_dir():
        return FolderCamera(config)
    return OpenCVCamera(config)


class StallDetector:
    """Camera health: stalled when no good frame arrived within ``timeout_ms``.

    Args:
        timeout_ms: Longest gap between good frames.
    """

    def __init__(self, timeout_ms: float) -> None:
        self.timeout_s = timeout_ms / 1000.0
        self._last_s: float | None = None

    def frame(self, now_s: float) -> None:
        """Record a good frame at ``now_s`` (monotonic seconds)."""
        self._last_s = now_s

    def start(self, now_s: float) -> None:
        """Start the clock (the first frame is due within the timeout)."""
        self._last_s = now_s

    def gap_s(self, now_s: float) -> float:
        """Return the seconds since the last good frame (or the start)."""
        return float("inf") if self._last_s is None else now_s - self._last_s

    def stalled(self, now_s: float) -> bool:
        """Return True when the last good frame is older than the timeout."""
        return self.gap_s(now_s) > self.timeout_s


class FrameGrabber:
    """Read a camera on a thread of its own; the loop waits for the next frame with a timeout.

    A device that hangs inside ``read()`` then stalls the grabber, not the control loop,
    which sees no frame within its timeout and stops the motors.

    Args:
        camera: The camera; opened here if it is not (again every :data:`REOPEN_S`
            while it will not open).
    """

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        self._cond = threading.Condition()
        self._latest: tuple[NDArray[np.uint8], float] | None = None
        self._count = 0
        self._taken = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cvarl-camera", daemon=True)
        #: The last read error, ``None`` after a good frame.
        self.error: str | None = None

    def start(self) -> FrameGrabber:
        """Start reading."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop reading (the camera stays open)."""
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.camera.open().read()
            except CameraError as err:
                self.error = str(err)
                self._stop.wait(0.05 if self.camera.is_open else REOPEN_S)
                continue
            with self._cond:
                self._latest = frame
                self._count += 1
                self.error = None
                self._cond.notify_all()

    def next(self, timeout_s: float) -> tuple[NDArray[np.uint8], float] | None:
        """Return the newest frame not yet returned, waiting up to ``timeout_s``; or None."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._count > self._taken, timeout_s):
                return None
            self._taken = self._count
            return self._latest
