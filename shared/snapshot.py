"""The robot's camera snapshot for the operator's view: a JPEG with the step it came from.

A robot puts one :class:`Snapshot` on ``<p>/robot/<id>/snapshot`` at most twice a second
(congestion control DROP: a view is best effort and never slows the robot; docs/WIRE.md
§12). It carries the downscaled frame, the ObsAction of the same control step (the blobs'
features, the action, the mode, the discrete state) and what the policy saw in it: the
Q-value of every action and each object's canonical states. The view draws the blobs on
the frame from the step's features, so a snapshot needs nothing else to be shown.

Wire form (msgpack shown as JSON)::

    {"v": 1, "type": "snapshot", "robot": "r1", "jpeg": <bin, FF D8 ...>,
     "width_px": 320, "height_px": 240, "scale": 0.5,
     "obs": {"robot": "r1", "boot": "5f0c...", "seq": 41, ...},  # an ObsAction's fields
     "q": [0.1, 0.4, ...],                # one per action; nil without a model
     "mu": {"ball": [0.3, -1.2], "goal": null}}   # nil: not visible or warming up

Features in ``obs`` are in the camera frame's pixels; times ``scale`` they are in the
JPEG's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import SchemaError
from cvarl.shared.messages import Message, ObsAction, show

__all__ = ["MAX_JPEG_BYTES", "MAX_SIDE_PX", "Snapshot"]

#: Largest JPEG a snapshot carries (a 640 x 480 frame at quality 95 is about 100 KiB).
MAX_JPEG_BYTES = 256 * 1024
#: Largest width or height of a snapshot's JPEG.
MAX_SIDE_PX = 4096
_JPEG_MAGIC = b"\xff\xd8"


def _finite_floats(owner: str, values: object, length: int | None = None) -> None:
    if not isinstance(values, tuple):
        raise SchemaError(f"{owner}: expected an array of numbers, got {show(values)}")
    if length is not None and len(values) != length:
        raise SchemaError(f"{owner}: expected {length} numbers, got {len(values)}")
    for value in values:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SchemaError(f"{owner}: expected numbers, got {show(value)}")
        if not math.isfinite(value):
            raise SchemaError(
                f"{owner}: expected finite numbers, got {value}", category="not_finite"
            )


@dataclass(frozen=True, kw_only=True)
class Snapshot(Message):
    """One downscaled camera frame of a robot, with its control step and its policy's values.

    Attributes:
        robot: Robot id; ``obs.robot`` must be the same.
        obs: The ObsAction of the step whose frame this is.
        jpeg: The frame, JPEG-encoded (at most :data:`MAX_JPEG_BYTES`).
        width_px: The JPEG's width.
        height_px: The JPEG's height.
        scale: JPEG pixels per camera-frame pixel, in (0, 1]: ``obs``'s features times
            ``scale`` are positions in the JPEG.
        q: Q of every action (action-table order) in the step's state; ``None`` without
            a model.
        mu: Per object of the model, its canonical states the policy acted on, ``None``
            while it is not visible or warming up; empty without a model.
    """

    TYPE: ClassVar[str] = "snapshot"
    SPEC: ClassVar[dict[str, str]] = {
        "robot": "str",
        "jpeg": "bytes",
        "width_px": "int",
        "height_px": "int",
        "scale": "float",
    }

    robot: str
    obs: ObsAction
    jpeg: bytes
    width_px: int
    height_px: int
    scale: float
    q: tuple[float, ...] | None = None
    mu: Mapping[str, tuple[float, ...] | None] = field(default_factory=dict)

    def _check(self) -> None:
        if not isinstance(self.obs, ObsAction):
            raise SchemaError(f"Snapshot.obs: expected an ObsAction, got {show(self.obs)}")
        if self.obs.robot != self.robot:
            raise SchemaError(
                f"Snapshot.obs.robot: expected the snapshot's robot {self.robot!r}, got "
                f"{self.obs.robot!r}"
            )
        if len(self.jpeg) > MAX_JPEG_BYTES or not self.jpeg.startswith(_JPEG_MAGIC):
            raise SchemaError(
                f"Snapshot.jpeg: expected a JPEG (FF D8 ...) of at most {MAX_JPEG_BYTES} bytes, "
                f"got {len(self.jpeg)} bytes starting {self.jpeg[:2].hex() or 'empty'}"
            )
        for name in ("width_px", "height_px"):
            side = getattr(self, name)
            if not 1 <= side <= MAX_SIDE_PX:
                raise SchemaError(f"Snapshot.{name}: expected 1 .. {MAX_SIDE_PX}, got {side}")
        if not 0 < self.scale <= 1:
            raise SchemaError(f"Snapshot.scale: expected 0 < scale <= 1, got {self.scale}")
        if self.q is not None:
            _finite_floats("Snapshot.q", self.q, len(ACTION_TABLE))
        if not isinstance(self.mu, Mapping):
            raise SchemaError(f"Snapshot.mu: expected a map, got {show(self.mu)}")
        for name, states in self.mu.items():
            if not isinstance(name, str):
                raise SchemaError(f"Snapshot.mu: expected string keys, got {show(name)}")
            if states is not None:
                _finite_floats(f"Snapshot.mu[{name!r}]", states)

    def _to_wire(self) -> dict[str, Any]:
        wire = super()._to_wire()
        wire["obs"] = self.obs._to_wire()
        return wire

    @classmethod
    def _from_wire(cls, data: Mapping[str, Any]) -> Snapshot:
        raw = data.get("obs")
        if not isinstance(raw, Mapping):
            raise SchemaError(
                f"Snapshot.obs: expected a map of ObsAction fields, got {show(raw)}",
                category="missing_field" if raw is None else "invalid",
            )
        mu = data.get("mu", {})
        if isinstance(mu, Mapping):
            mu = {k: tuple(v) if isinstance(v, list) else v for k, v in mu.items()}
        return super()._from_wire({**data, "obs": ObsAction._from_wire(raw), "mu": mu})
