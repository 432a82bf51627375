"""The robot's own motion since each object was last in view, from its own commands.

A camera shows the robot only what is in front of it. Once the ball or the goal leaves the
image, where it is now depends on how the robot has moved since: :class:`EgoMotion` keeps,
per object, that motion integrated from the commands the robot applied (dead reckoning of a
car-like robot, :class:`Kinematics`), in the robot's frame at the object's last sighting,
and zeroes it on every frame the object is in view. With the object's last features and
canonical states (which a lost object keeps), this is what a student needs to turn back to
the ball or to shoot at a goal no longer in view. Training and the robot compute it with
this one class (numpy alone).

The features, each for every object in turn: the frames since it was last in view
(capped at :data:`FRAMES_CAP`, divided by :data:`FRAMES_SCALE`), the heading change
dtheta (rad), the displacement dx (ahead) and dy (to the left) in metres, cos dtheta and
sin dtheta.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import BundleError

__all__ = [
    "FRAMES_CAP",
    "FRAMES_SCALE",
    "MEMORY_FEATURES",
    "EgoMotion",
    "Kinematics",
    "checked_number",
]

#: Features per object (see the module docstring).
MEMORY_FEATURES = 6
#: Frames unseen are counted up to this many (3 s at 30 Hz) ...
FRAMES_CAP = 90
#: ... and divided by this (1 s at 30 Hz).
FRAMES_SCALE = 30.0


def checked_number(where: str, value: Any, *, zero_allowed: bool = False) -> float:
    """Return a bundle field as a float if it is a finite number > 0 (or >= 0).

    Raises:
        BundleError: Naming ``where``, if it is not.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BundleError(f"{where}: expected a number, got {value!r}")
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero_allowed):
        bound = ">= 0" if zero_allowed else "> 0"
        raise BundleError(f"{where}: expected a finite number {bound}, got {value}")
    return float(value)


@dataclass(frozen=True)
class Kinematics:
    """How far one frame's command moves the robot (a car-like robot, u = [v, phi]).

    Attributes:
        step_m: Distance driven in one frame at v = 1 (top speed / frame rate).
        yaw_step_rad: Heading change in one frame at v = 1, phi = 1 (v = -1 turns the
            other way; phi = 0 drives straight).
    """

    step_m: float
    yaw_step_rad: float

    def __post_init__(self) -> None:
        for name in ("step_m", "yaw_step_rad"):
            object.__setattr__(self, name, checked_number(f"memory.{name}", getattr(self, name)))

    def fields(self) -> dict[str, float]:
        """Return the kinematics as a bundle's ``policy.mlp.memory`` map."""
        return {"step_m": self.step_m, "yaw_step_rad": self.yaw_step_rad}

    @classmethod
    def decode(cls, raw: Any) -> Kinematics:
        """Return the kinematics of a ``policy.mlp.memory`` map.

        Raises:
            BundleError: If the map's keys or values are not the kinematics'.
        """
        keys = {"step_m", "yaw_step_rad"}
        if not isinstance(raw, Mapping) or set(raw) != keys:
            raise BundleError(f"bundle.policy.mlp.memory: expected a map of {sorted(keys)}")
        return cls(raw["step_m"], raw["yaw_step_rad"])


class EgoMotion:
    """Per object, the robot's motion since the object was last in view (module docstring).

    Args:
        n_objects: Objects tracked, in the student's object order.
        kinematics: How far a command moves the robot.
    """

    def __init__(self, n_objects: int, kinematics: Kinematics) -> None:
        self.kinematics = kinematics
        self._moved = np.zeros((n_objects, 3))  # dtheta, dx, dy per object

    def reset(self) -> None:
        """Start an episode: no motion yet."""
        self._moved[:] = 0.0

    def features(self, frames_unseen: Sequence[int]) -> NDArray[np.float64]:
        """Return this frame's features; an object in view now (0 frames unseen) is zeroed.

        Call it once the frame's visibility is known and before :meth:`moved`; calling it
        again before then returns the same.
        """
        unseen = np.asarray(frames_unseen, dtype=np.float64)
        self._moved[unseen == 0] = 0.0
        theta, dx, dy = self._moved.T
        frames = np.minimum(unseen, FRAMES_CAP) / FRAMES_SCALE
        return np.concatenate([frames, theta, dx, dy, np.cos(theta), np.sin(theta)])

    def moved(self, u: Sequence[float] | NDArray[np.float64]) -> None:
        """Integrate one frame's applied command u = [v, phi] into every object's motion."""
        v, phi = float(u[0]), float(u[1])
        step = v * self.kinematics.step_m
        theta = self._moved[:, 0]
        self._moved[:, 1] += step * np.cos(theta)
        self._moved[:, 2] += step * np.sin(theta)
        self._moved[:, 0] = theta + v * phi * self.kinematics.yaw_step_rad
