"""Where the robot believes the ball and the goal are, from its camera's geometry and its motion.

A student copying the shooter's teacher from pixel features and canonical states agrees
with it on about half of its own decisions: the teacher's rule is one of distances and
angles on the floor, which a small network does not recover from pixels. This belief
hands it those distances and angles, computed on the robot with numpy alone:

- **Ground positions** (:class:`CameraGeometry`): a blob's pixel is a ray from the
  camera (a pinhole of known field of view, height, tilt and forward offset); where it
  meets the plane of the ball's centre (the ball) or the floor (the goal's bottom
  corners) is the object's position ahead of and to the left of the robot's centre.
- **Dead reckoning** (:class:`~cvarl.shared.ego_motion.Kinematics`): the robot's pose
  in the frame it started the episode in, integrated from the commands it applied.
- **The belief**: the ball where it was last seen, in that frame, with a velocity from
  successive sightings (halved towards the last estimate each frame), rolled on at the
  ball's deceleration while out of view; the goal's centre (midway between its bottom
  corners) once seen. Both are given in the robot's current frame.

The features (:data:`BELIEF_FEATURES`): the ball ahead, left (m), its velocity ahead,
left (m/s), the time since it was last seen (s, capped at 3) and 1 once it has been seen
(all 0 and a time of 3 before); the goal centre ahead, left (m), its unit direction
(ahead, left) and 1 once seen (all 0 before). Training and the robot compute them with
:class:`Belief` (the trainer's view in :mod:`cvarl.offboard.learning.student_views`, the
robot's in :class:`cvarl.shared.policies.MlpPolicy`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.ego_motion import Kinematics, checked_number
from cvarl.shared.errors import BundleError

if TYPE_CHECKING:  # the bundle carries the belief's model: a run-time import would loop
    from cvarl.shared.bundle import Estimator

__all__ = [
    "BELIEF_FEATURES",
    "Belief",
    "BeliefModel",
    "CameraGeometry",
    "ball_and_goal",
    "roll_ahead",
]

#: Values of the belief's features (see the module docstring).
BELIEF_FEATURES = 11
#: The time since the ball was seen is capped at this (s).
_UNSEEN_CAP_S = 3.0
#: A new sighting within this many frames of the last one gives a velocity estimate.
_VELOCITY_GAP_FRAMES = 3


@dataclass(frozen=True)
class CameraGeometry:
    """The robot's pinhole camera: image size, fields of view and mounting.

    Attributes:
        width_px: Image width.
        height_px: Image height.
        hfov_rad: Horizontal field of view.
        vfov_rad: Vertical field of view.
        tilt_down_rad: Downward tilt of the optical axis (>= 0).
        height_m: The camera's height above the floor.
        offset_m: Its forward offset from the robot's centre (>= 0).
    """

    width_px: float
    height_px: float
    hfov_rad: float
    vfov_rad: float
    tilt_down_rad: float
    height_m: float
    offset_m: float

    def __post_init__(self) -> None:
        for f in fields(self):
            zero_allowed = f.name in ("tilt_down_rad", "offset_m")
            value = checked_number(
                f"belief.camera.{f.name}", getattr(self, f.name), zero_allowed=zero_allowed
            )
            object.__setattr__(self, f.name, value)

    def ground(self, u: float, v: float, z_m: float) -> tuple[float, float] | None:
        """Return where pixel (u, v)'s ray meets the plane at height ``z_m``.

        Returns:
            (ahead, left) of the robot's centre in metres, or ``None`` when the ray does
            not come down to that plane in front of the camera.
        """
        fx = (self.width_px / 2) / math.tan(self.hfov_rad / 2)
        fy = (self.height_px / 2) / math.tan(self.vfov_rad / 2)
        right, down = (u - (self.width_px - 1) / 2) / fx, (v - (self.height_px - 1) / 2) / fy
        st, ct = math.sin(self.tilt_down_rad), math.cos(self.tilt_down_rad)
        ahead, up = ct - st * down, -(st + ct * down)
        if up >= -1e-9:
            return None
        t = (z_m - self.height_m) / up
        return self.offset_m + t * ahead, -t * right


@dataclass(frozen=True)
class BeliefModel:
    """What the robot needs to hold the belief: its camera, its motion and the ball's.

    Attributes:
        camera: The camera's geometry.
        kinematics: How far a command moves the robot in one frame.
        frame_s: One frame's duration (s).
        ball_radius_m: The ball's radius (its centre's height).
        ball_decel_mps2: The ball's rolling deceleration.
    """

    camera: CameraGeometry
    kinematics: Kinematics
    frame_s: float
    ball_radius_m: float
    ball_decel_mps2: float

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraGeometry):
            raise BundleError(f"belief.camera: expected CameraGeometry, got {self.camera!r}")
        if not isinstance(self.kinematics, Kinematics):
            raise BundleError(f"belief.kinematics: expected Kinematics, got {self.kinematics!r}")
        for name in ("frame_s", "ball_radius_m", "ball_decel_mps2"):
            object.__setattr__(self, name, checked_number(f"belief.{name}", getattr(self, name)))

    def fields(self) -> dict[str, Any]:
        """Return the model as a bundle's ``policy.mlp.belief`` map."""
        return {
            "camera": {f.name: getattr(self.camera, f.name) for f in fields(self.camera)},
            "kinematics": self.kinematics.fields(),
            "frame_s": self.frame_s,
            "ball_radius_m": self.ball_radius_m,
            "ball_decel_mps2": self.ball_decel_mps2,
        }

    @classmethod
    def decode(cls, raw: Any) -> BeliefModel:
        """Return the model of a ``policy.mlp.belief`` map.

        Raises:
            BundleError: If the map's keys or values are not the model's.
        """
        keys = {"camera", "kinematics", "frame_s", "ball_radius_m", "ball_decel_mps2"}
        camera_keys = {f.name for f in fields(CameraGeometry)}
        if (
            not isinstance(raw, Mapping)
            or set(raw) != keys
            or not isinstance(raw["camera"], Mapping)
            or set(raw["camera"]) != camera_keys
        ):
            raise BundleError(
                f"bundle.policy.mlp.belief: expected a map of {sorted(keys)}, its camera a "
                f"map of {sorted(camera_keys)}"
            )
        return cls(
            camera=CameraGeometry(**raw["camera"]),
            kinematics=Kinematics.decode(raw["kinematics"]),
            frame_s=raw["frame_s"],
            ball_radius_m=raw["ball_radius_m"],
            ball_decel_mps2=raw["ball_decel_mps2"],
        )


def roll_ahead(
    ball: Sequence[float], t_s: float, decel_mps2: float
) -> tuple[float, float, float, float]:
    """Return a ball's state (x, y, vx, vy) after rolling ``t_s`` at constant deceleration."""
    bx, by, vx, vy = ball
    speed = math.hypot(vx, vy)
    if speed < 1e-6:
        return bx, by, 0.0, 0.0
    rolling = min(t_s, speed / decel_mps2)
    travel = speed * rolling - 0.5 * decel_mps2 * rolling * rolling
    slowed = max(0.0, speed - decel_mps2 * t_s) / speed
    return bx + vx / speed * travel, by + vy / speed * travel, vx * slowed, vy * slowed


def ball_and_goal(estimators: Sequence[Estimator]) -> tuple[str, str]:
    """Return the names of the estimators' ball and goal objects (by their kind).

    Raises:
        ValueError: If there is no ball or no goal among them.
    """
    names = {est.kind: est.object for est in estimators}
    if "ball" not in names or "goal" not in names:
        raise ValueError(
            f"a belief needs a ball and a goal object, the models are of {sorted(names)}"
        )
    return names["ball"], names["goal"]


class Belief:
    """The robot's belief of the ball and the goal over an episode (module docstring).

    Args:
        model: The camera, motion and ball it is computed with.
    """

    def __init__(self, model: BeliefModel) -> None:
        self.model = model
        self.reset()

    def reset(self) -> None:
        """Start an episode: at the origin, nothing seen."""
        self._pose = [0.0, 0.0, 0.0]
        self._frame = 0
        self._ball: tuple[float, float, float, float] | None = None
        self._ball_frame = 0
        self._goal: tuple[float, float] | None = None

    def observe(self, ball: NDArray[np.float64], goal: NDArray[np.float64]) -> NDArray[np.float64]:
        """Take in this frame's ball and goal features (NaN: not visible); return the features.

        Call it once per frame, before :meth:`moved` with the frame's command.
        """
        model = self.model
        if not np.isnan(ball[0]):
            seen = model.camera.ground(float(ball[0]), float(ball[1]), model.ball_radius_m)
            if seen is not None:
                self._saw_ball(*self._to_start(*seen))
        if not np.isnan(goal[0]):
            left = model.camera.ground(float(goal[2]), float(goal[3]), 0.0)
            right = model.camera.ground(float(goal[6]), float(goal[7]), 0.0)
            if left is not None and right is not None:
                middle = (0.5 * (left[0] + right[0]), 0.5 * (left[1] + right[1]))
                self._goal = self._to_start(*middle)
        return np.asarray(self._ball_features() + self._goal_features(), dtype=np.float64)

    def moved(self, u: NDArray[np.float64] | tuple[float, float]) -> None:
        """Integrate one frame's applied command u = [v, phi] into the robot's pose."""
        v, phi = float(u[0]), float(u[1])
        x, y, theta = self._pose
        step = v * self.model.kinematics.step_m
        self._pose = [
            x + step * math.cos(theta),
            y + step * math.sin(theta),
            theta + v * phi * self.model.kinematics.yaw_step_rad,
        ]
        self._frame += 1

    def _saw_ball(self, x: float, y: float) -> None:
        gap = self._frame - self._ball_frame
        if self._ball is not None and gap <= _VELOCITY_GAP_FRAMES:
            dt = max(gap, 1) * self.model.frame_s
            vx, vy = (x - self._ball[0]) / dt, (y - self._ball[1]) / dt
            vx, vy = 0.5 * (vx + self._ball[2]), 0.5 * (vy + self._ball[3])
        else:
            vx = vy = 0.0
        self._ball, self._ball_frame = (x, y, vx, vy), self._frame

    def _ball_features(self) -> list[float]:
        if self._ball is None:
            return [0.0, 0.0, 0.0, 0.0, _UNSEEN_CAP_S, 0.0]
        t = (self._frame - self._ball_frame) * self.model.frame_s
        x, y, vx, vy = roll_ahead(self._ball, t, self.model.ball_decel_mps2)
        ahead, left = self._to_robot(x, y)
        c, s = math.cos(self._pose[2]), math.sin(self._pose[2])
        return [ahead, left, vx * c + vy * s, -vx * s + vy * c, min(t, _UNSEEN_CAP_S), 1.0]

    def _goal_features(self) -> list[float]:
        if self._goal is None:
            return [0.0, 0.0, 0.0, 0.0, 0.0]
        ahead, left = self._to_robot(*self._goal)
        distance = math.hypot(ahead, left) or 1e-9
        return [ahead, left, ahead / distance, left / distance, 1.0]

    def _to_start(self, ahead: float, left: float) -> tuple[float, float]:
        x, y, theta = self._pose
        c, s = math.cos(theta), math.sin(theta)
        return x + ahead * c - left * s, y + ahead * s + left * c

    def _to_robot(self, x: float, y: float) -> tuple[float, float]:
        px, py, theta = self._pose
        c, s = math.cos(theta), math.sin(theta)
        dx, dy = x - px, y - py
        return dx * c + dy * s, -dx * s + dy * c
