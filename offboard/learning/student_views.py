"""What a student sees at each frame: the robot's camera view, or the true state (a diagnostic).

A view turns the world at one frame into the student's input and a hold key (the state the
action rule compares), and is told each action applied:

- :class:`CameraView`: what the robot sees, as an ``mlp`` bundle's network reads it
  (:func:`~cvarl.shared.mlp.student_input` over the robot's own camera features and its
  identified models), with ``memory`` also the robot's own motion since each object was
  last in view (:class:`~cvarl.shared.ego_motion.EgoMotion`).
- :class:`BeliefView`: the robot's belief of the ball and the goal in its own frame,
  from its camera's geometry and its own motion (:class:`~cvarl.shared.belief.Belief`).
  It deploys too: an ``mlp`` bundle carries what the robot computes it with.
- :class:`TrueStateView`: the true state in the robot's own frame and the robot's pose on
  the field. No robot can run it; a student copying through it shows how much of the
  teacher's skill a copy keeps when nothing is hidden, so the gap to the camera view's
  student is what the camera view lacks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.belief import Belief, BeliefModel, CameraGeometry, ball_and_goal
from cvarl.shared.bundle import Estimator
from cvarl.shared.canonical_state import CanonicalState
from cvarl.shared.ego_motion import EgoMotion, Kinematics
from cvarl.shared.mlp import student_input
from cvarl.sim.config import SimConfig
from cvarl.sim.world import World, features_to_arrays

__all__ = [
    "VIEWS",
    "BeliefView",
    "CameraView",
    "StudentView",
    "TrueStateView",
    "belief_model",
    "robot_kinematics",
]

#: The views by name: the camera's, the camera's with the robot's motion since each
#: object was last in view, the robot's belief of the ball and the goal (these deploy),
#: and the true state's (a diagnostic).
VIEWS = ("camera", "memory", "belief", "truth")


class StudentView(Protocol):
    """A student's input at each frame."""

    #: Whether a robot can run a student of this view (as an ``mlp`` bundle).
    deploys: bool

    def reset(self) -> None:
        """Start a trial."""

    def observe(self, world: World, robot: int) -> tuple[int, NDArray[np.float64]]:
        """Return this frame's hold key and the student's input."""

    def executed(self, action: int) -> None:
        """Take note of the action applied at the frame last observed."""


def robot_kinematics(config: SimConfig) -> Kinematics:
    """Return how far one frame's command moves the simulator's robot."""
    robot, hz = config.robot, config.physics.control_hz
    return Kinematics(step_m=robot.max_speed_mps / hz, yaw_step_rad=robot.yaw_rate(1.0, 1.0) / hz)


def belief_model(config: SimConfig) -> BeliefModel:
    """Return what the simulator's robot computes its belief with: its camera, motion, ball."""
    camera = config.camera
    geometry = CameraGeometry(
        width_px=camera.width_px,
        height_px=camera.height_px,
        hfov_rad=camera.hfov_rad,
        vfov_rad=camera.vfov_rad,
        tilt_down_rad=camera.tilt_down_rad,
        height_m=camera.height_m,
        offset_m=camera.offset_m,
    )
    return BeliefModel(
        camera=geometry,
        kinematics=robot_kinematics(config),
        frame_s=1.0 / config.physics.control_hz,
        ball_radius_m=config.ball.radius_m,
        ball_decel_mps2=config.ball.rolling_decel_mps2,
    )


class CameraView:
    """What the robot sees: each object's leading canonical states, codes and features.

    Args:
        estimators: The robot's identified models (the objects, in the network's order).
        dims: Leading canonical states per object.
        width_px: The camera's image width.
        memory: How the robot's commands move it, to add its motion since each object was
            last in view; ``None``: the view without it.
    """

    deploys = True

    def __init__(
        self,
        estimators: Sequence[Estimator],
        dims: Sequence[int],
        *,
        width_px: int,
        memory: Kinematics | None = None,
    ):
        self.objects = tuple(est.object for est in estimators)
        self.state = CanonicalState(
            estimators, width_px=width_px, leading=list(dims), current_frame=True
        )
        self.memory = memory
        self._ego = None if memory is None else EgoMotion(len(self.objects), memory)
        self._ys: dict[str, NDArray[np.float64]] = {}

    def reset(self) -> None:
        """Forget the history and the robot's motion."""
        self.state.reset()
        if self._ego is not None:
            self._ego.reset()

    def observe(self, world: World, robot: int) -> tuple[int, NDArray[np.float64]]:
        """Return the canonical state's key and the network's input at this frame."""
        self._ys = features_to_arrays(world.observe_tuples(robot, self.objects))
        key, codes = self.state.observe(self._ys)
        ys = [self._ys[name] for name in self.objects]
        if self._ego is None:
            return key, student_input(self.state.z, codes, ys)
        moved = self._ego.features(self.state.lost.frames_unseen())
        return key, student_input(self.state.z, codes, ys, moved)

    def executed(self, action: int) -> None:
        """Append the frame and its action to the history; move the robot."""
        self.state.push(ACTION_TABLE[action], self._ys)
        if self._ego is not None:
            self._ego.moved(ACTION_TABLE[action])


class BeliefView(CameraView):
    """The robot's belief of the ball and the goal, as a ``belief`` network reads it.

    Its hold key is the canonical state's, as on the robot.

    Args:
        estimators: The robot's identified models (a ball's and a goal's among them).
        dims: Leading canonical states per object (for the hold key).
        width_px: The camera's image width.
        model: What the belief is computed with.

    Raises:
        ValueError: If the estimators have no ball or no goal.
    """

    def __init__(
        self,
        estimators: Sequence[Estimator],
        dims: Sequence[int],
        *,
        width_px: int,
        model: BeliefModel,
    ):
        super().__init__(estimators, dims, width_px=width_px)
        self._ball_goal = ball_and_goal(estimators)
        self.belief = Belief(model)

    def reset(self) -> None:
        """Forget the history and the belief."""
        super().reset()
        self.belief.reset()

    def observe(self, world: World, robot: int) -> tuple[int, NDArray[np.float64]]:
        """Return the canonical state's key and the belief's features at this frame."""
        self._ys = features_to_arrays(world.observe_tuples(robot, self.objects))
        key, _ = self.state.observe(self._ys)
        ball, goal = self._ball_goal
        return key, self.belief.observe(self._ys[ball], self._ys[goal])

    def executed(self, action: int) -> None:
        """Append the frame and its action to the history; move the robot."""
        super().executed(action)
        self.belief.moved(ACTION_TABLE[action])


class TrueStateView:
    """The true state of the task's objects in the robot's frame, and where the robot stands.

    The input, per object of the task, in the robot's frame (x ahead, y to the left,
    metres): the ball's position and velocity (4 values), the goal mouth's centre (2), the
    other robot's position (2; 0, 0 when there is none); then the robot's own x, y and the
    cosine and sine of its heading on the field. Only the task's objects, as the camera
    view has: the other robot's position, which the shooter's teacher never uses, drew a
    copy through this view from 29% to 12% goals on the validation trials (it correlates
    with the teacher's actions on the teacher's own trials). Its hold key is constant:
    under the ``state`` rule an action is held for the cap.

    Args:
        objects: The task's objects (``ball``, ``goal``, ``robot``), in input order.

    Raises:
        ValueError: If an object is none of those.
    """

    deploys = False

    def __init__(self, objects: Sequence[str]) -> None:
        unknown = set(objects) - set(_TRUE_STATE_SIZES)
        if unknown:
            raise ValueError(
                f"TrueStateView: objects {sorted(unknown)} have no true state here; "
                f"expected some of {sorted(_TRUE_STATE_SIZES)}"
            )
        self.objects = tuple(objects)

    def reset(self) -> None:
        """Nothing to forget: the input is this frame's state alone."""

    def observe(self, world: World, robot: int) -> tuple[int, NDArray[np.float64]]:
        """Return the constant key and the true-state input at this frame."""
        truth = world.truth(robot)
        rx, ry, heading = truth["pose"]
        cos, sin = math.cos(heading), math.sin(heading)

        def ahead_left(dx: float, dy: float) -> tuple[float, float]:
            return dx * cos + dy * sin, -dx * sin + dy * cos

        x: list[float] = []
        for name in self.objects:
            if name == "ball":
                bx, by, bvx, bvy = truth["ball"]
                x += [*ahead_left(bx - rx, by - ry), *ahead_left(bvx, bvy)]
            elif name == "goal":
                goal = truth["goal"]
                centre_y = 0.5 * (goal["y_left_m"] + goal["y_right_m"])
                x += ahead_left(goal["x_m"] - rx, centre_y - ry)
            else:
                other = truth["other"]
                x += ahead_left(other[0] - rx, other[1] - ry) if other is not None else (0, 0)
        x += [rx, ry, cos, sin]
        return 0, np.asarray(x, dtype=np.float64)

    def executed(self, action: int) -> None:
        """Nothing to keep."""


#: Values of each object's true state in :class:`TrueStateView`'s input.
_TRUE_STATE_SIZES = {"ball": 4, "goal": 2, "robot": 2}
