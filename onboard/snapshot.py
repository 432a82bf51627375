"""Camera snapshots for the operator's view, made off the control loop.

The loop asks :meth:`Snapshotter.due` each step (a comparison) and, at most ``snapshot.hz``
times a second, hands over its frame, the step's ObsAction and the policy's
:class:`~cvarl.shared.policy.Insight` with :meth:`Snapshotter.offer` (a slot assignment:
the cameras return a new array per frame, so it is not copied). A thread of its own
downscales the frame to ``snapshot.width_px`` (OpenCV's area filter), encodes it as JPEG
(both release the GIL), builds the :class:`~cvarl.shared.snapshot.Snapshot` and hands the
payload to ``publish`` (the stream's DROP publisher). A snapshot not yet taken when the
next one comes is replaced: the view wants the newest frame, never a queue of old ones.

Example (robot TOML)::

    [snapshot]
    hz = 2.0          # 0 turns snapshots off
    width_px = 320
    jpeg_quality = 70
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import ConfigError, SchemaError
from cvarl.shared.messages import ObsAction, encode
from cvarl.shared.policy import Insight
from cvarl.shared.snapshot import MAX_SIDE_PX, Snapshot

__all__ = ["MAX_SNAPSHOT_HZ", "SnapshotConfig", "Snapshotter"]

logger = logging.getLogger(__name__)

#: The highest snapshot rate a robot may be configured with (docs/WIRE.md §12).
MAX_SNAPSHOT_HZ = 2.0


@dataclass(frozen=True, kw_only=True)
class SnapshotConfig:
    """The camera snapshots a robot publishes for the operator's view (``cvarl view``).

    Attributes:
        hz: Snapshots a second, at most :data:`MAX_SNAPSHOT_HZ`; 0 turns them off.
        width_px: Width of the JPEG (the height keeps the frame's aspect); a narrower
            frame is sent at its own size.
        jpeg_quality: JPEG quality, 1 to 100.
    """

    hz: float = 2.0
    width_px: int = 320
    jpeg_quality: int = 70

    def __post_init__(self) -> None:
        if not 0 <= self.hz <= MAX_SNAPSHOT_HZ:
            raise ConfigError(
                f"snapshot.hz: expected 0 (off) .. {MAX_SNAPSHOT_HZ}, got {self.hz}; the view "
                "is best effort and must not load the robot's link"
            )
        if not 16 <= self.width_px <= MAX_SIDE_PX:
            raise ConfigError(
                f"snapshot.width_px: expected 16 .. {MAX_SIDE_PX}, got {self.width_px}"
            )
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"snapshot.jpeg_quality: expected 1 .. 100, got {self.jpeg_quality}")


_Offer = tuple[NDArray[np.uint8], ObsAction, Insight | None]


class Snapshotter:
    """Downscale, encode and publish the frames the control loop offers (see the module).

    Args:
        config: Rate, size and quality.
        publish: Called on this object's thread with each encoded Snapshot; it must not
            block (the stream's DROP publisher).
    """

    def __init__(self, config: SnapshotConfig, publish: Callable[[bytes], None]) -> None:
        if config.hz <= 0:
            raise ValueError("Snapshotter: snapshot.hz is 0 (off); make none")
        self.config = config
        self._publish = publish
        self._period_s = 1.0 / config.hz
        self._next_s = -np.inf
        self._slot: _Offer | None = None
        self._wake = threading.Condition()
        self._stopping = False
        #: Counters (written by the thread): snapshots published, and failed to encode.
        self.published = 0
        self.failed = 0
        self._thread = threading.Thread(target=self._run, name="cvarl-snapshot", daemon=True)
        self._thread.start()

    def __repr__(self) -> str:
        return f"Snapshotter({self.config.hz} Hz)"

    def due(self, now_s: float) -> bool:
        """Return whether a snapshot is due at ``now_s`` (the loop's clock, seconds)."""
        return now_s >= self._next_s

    def offer(
        self, now_s: float, frame: NDArray[np.uint8], obs: ObsAction, insight: Insight | None
    ) -> None:
        """Hand over a step's frame, ObsAction and policy insight; returns at once."""
        self._next_s = now_s + self._period_s
        with self._wake:
            self._slot = (frame, obs, insight)
            self._wake.notify()

    def close(self) -> None:
        """Stop the thread (an offer not yet taken is dropped)."""
        with self._wake:
            self._stopping = True
            self._wake.notify()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._slot is None and not self._stopping:
                    self._wake.wait()
                if self._stopping:
                    return
                offered, self._slot = self._slot, None
            try:
                payload = self.encode(*offered)
            except (cv2.error, SchemaError) as err:
                self.failed += 1
                logger.warning("%s: snapshot not made: %s (%d so far)", self, err, self.failed)
                continue
            self._publish(payload)
            self.published += 1

    def encode(self, frame: NDArray[np.uint8], obs: ObsAction, insight: Insight | None) -> bytes:
        """Return the encoded Snapshot of one frame.

        Args:
            frame: The camera frame, shape (H, W, 3), BGR.
            obs: The ObsAction of the frame's step.
            insight: What the policy saw in it, ``None`` without a model.

        Raises:
            SchemaError: If the JPEG is too large for a snapshot (lower ``jpeg_quality``).
        """
        height, width = frame.shape[:2]
        scale = min(1.0, self.config.width_px / width)
        size = (max(1, round(width * scale)), max(1, round(height * scale)))
        small = frame if scale == 1.0 else cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality])
        if not ok:
            raise SchemaError(f"{self}: OpenCV could not encode a {width}x{height} frame as JPEG")
        q, mu = None, {}
        if insight is not None:
            q = tuple(float(v) for v in insight.q)
            mu = {
                name: None if m is None else tuple(float(v) for v in m)
                for name, m in insight.mu.items()
            }
        return encode(
            Snapshot(
                robot=obs.robot,
                obs=obs,
                jpeg=jpeg.tobytes(),
                width_px=size[0],
                height_px=size[1],
                scale=size[0] / width,
                q=q,
                mu=mu,
            )
        )
