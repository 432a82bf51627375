"""The batched world: N soccer worlds stepped together as arrays, checked against pymunk.

:class:`BatchWorld` holds N copies of :class:`~cvarl.sim.world.World` (the same field,
ball, robots, camera and rules) as arrays, and steps them all with one call into compiled
kernels: :mod:`cvarl.sim.batch_physics` (the control step, contact by contact as chipmunk
takes it) and :mod:`cvarl.sim.batch_camera` (each robot's projection of the objects)::

    world = BatchWorld(SimConfig(), n_worlds=1024, n_robots=2)
    world.reset(np.arange(1024), robots, balls)  # robots (k, 2, 3), balls (k, 4)
    events = world.step(actions)                 # actions (N, 2) indices into ACTION_TABLE
    rows = world.observe(0)                      # (N, 17): ball 2, goal 8, line 4, robot 3
    truth = world.truth(7)                       # World.truth(0) of world 7

The pymunk world stays the reference: the fleet, evaluation and every reported success
rate run there; this one trains. ``tests/sim/test_batch*.py`` check them against each
other (contacts, features, the hand-coded controllers' success, CVA's orders).

Camera noise (``camera.noise_px``) is drawn from the batch's own generator, so with noise
on the two worlds agree in distribution, not sample by sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import MappingProxyType
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.sim.batch_camera import COLUMNS, WIDTH, camera_vector, observe_worlds
from cvarl.sim.batch_physics import geometry, motion_table, scratch, step_worlds, wall_segments
from cvarl.sim.camera import Camera
from cvarl.sim.config import SimConfig
from cvarl.sim.field import Field
from cvarl.sim.world import OBJECTS

__all__ = ["COLUMNS", "BatchEvents", "BatchWorld"]


class BatchEvents(NamedTuple):
    """What happened in each world during one control step (arrays reused by the next).

    Attributes:
        goal: The ball went into the goal, shape (N,).
        ball_out: The ball touched a wall outside the goal mouth, shape (N,).
        touches: Robot touches the ball after the step, shape (N, R).
        blocked: Robot was held back by a wall or a post, shape (N, R).
        collided: Robot's body would have overlapped another robot's, shape (N, R).
    """

    goal: NDArray[np.bool_]
    ball_out: NDArray[np.bool_]
    touches: NDArray[np.bool_]
    blocked: NDArray[np.bool_]
    collided: NDArray[np.bool_]


class BatchWorld:
    """N worlds of the field, a ball and ``n_robots`` robots, stepped together.

    Args:
        config: Sizes, speeds, camera and physics settings (one for every world).
        n_worlds: N, the number of worlds; at least 1.
        n_robots: Robots per world; at least 1.
        seed: Seeds the camera-noise generator (used only when ``camera.noise_px`` > 0).
        threads: Threads the kernels run on; ``None``: numba's own count (the cores).
            Default 1: on the shared 2-core machine a second thread paid only at large
            N with the other core free (``bench/learn_speed.py --threads 2``).

    Raises:
        ConfigError: If ``n_worlds``, ``n_robots`` or ``threads`` is below 1.

    Attributes:
        pose: Robots' (x_m, y_m, heading_rad), shape (N, R, 3).
        ball: Balls' (x_m, y_m, vx_mps, vy_mps), shape (N, 4).
        steps: Control steps since each world's reset, shape (N,).
        events: The last step's events (:class:`BatchEvents`).
        rows: The last observation (:meth:`observe`), shape (N, 17).
    """

    def __init__(
        self,
        config: SimConfig | None = None,
        *,
        n_worlds: int,
        n_robots: int = 1,
        seed: int | None = None,
        threads: int | None = 1,
    ) -> None:
        self.config = config = config or SimConfig()
        if n_worlds < 1:
            raise ConfigError(f"n_worlds: expected >= 1, got {n_worlds}")
        if n_robots < 1:
            raise ConfigError(f"n_robots: expected >= 1, got {n_robots}")
        if threads is not None and not 1 <= threads <= numba.config.NUMBA_NUM_THREADS:
            raise ConfigError(
                f"threads: expected 1..{numba.config.NUMBA_NUM_THREADS}, got {threads}"
            )
        self.n_worlds, self.n_robots = n_worlds, n_robots
        self.threads = threads
        self.field = Field(config.field)
        self._geometry = geometry(config)
        self._segments = wall_segments(config)
        self._motion = motion_table(config)
        camera = Camera(config.camera, self.field)
        self._camera = camera_vector(camera)
        ul, bl, ur, br = self.field.goal_corners
        self._goal_loop = np.array([ul, bl, br, ur], dtype=np.float64)
        self._line = np.array(self.field.observed_line, dtype=np.float64)
        r = config.robot
        self._box = np.array([r.length_m / 2, r.width_m / 2, r.height_m], dtype=np.float64)
        self._noise_px = config.camera.noise_px
        self._rng = np.random.default_rng(seed)
        self.goal_truth = MappingProxyType(
            {
                "x_m": self.field.half_length_m,
                "y_left_m": self.field.goal_half_width_m,
                "y_right_m": -self.field.goal_half_width_m,
                "height_m": config.field.goal_height_m,
                "depth_m": config.field.goal_depth_m,
            }
        )
        n = n_worlds
        self.pose = np.zeros((n, n_robots, 3))
        self.ball = np.zeros((n, 4))
        self._bias = np.zeros((n, 2))
        self._contacts, self._robot_work = scratch(n, n_robots, len(self._segments))
        self.steps = np.zeros(n, dtype=np.int64)
        self._scored = np.zeros(n, dtype=np.bool_)
        self.events = BatchEvents(
            goal=np.zeros(n, dtype=np.bool_),
            ball_out=np.zeros(n, dtype=np.bool_),
            touches=np.zeros((n, n_robots), dtype=np.bool_),
            blocked=np.zeros((n, n_robots), dtype=np.bool_),
            collided=np.zeros((n, n_robots), dtype=np.bool_),
        )
        self.rows = np.full((n, WIDTH), np.nan)
        self._all = np.arange(n, dtype=np.int64)
        self._want = {}
        self._ready = False

    def reset(self, index: ArrayLike, robots: ArrayLike, balls: ArrayLike) -> None:
        """Start the worlds ``index`` afresh from the given robot poses and ball states.

        Args:
            index: World indices, shape (k,).
            robots: (x_m, y_m, heading_rad) per robot, shape (k, R, 3).
            balls: (x_m, y_m, vx_mps, vy_mps), shape (k, 4).

        Raises:
            ConfigError: If a shape is wrong, an index is out of range or a value is not
                finite. The first call must start every world.
        """
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        poses = np.asarray(robots, dtype=np.float64)
        state = np.asarray(balls, dtype=np.float64)
        k, r = len(idx), self.n_robots
        if poses.shape != (k, r, 3) or state.shape != (k, 4):
            raise ConfigError(
                f"reset: expected robots of shape ({k}, {r}, 3) and balls of shape ({k}, 4), "
                f"got {poses.shape} and {state.shape}"
            )
        if k and (idx.min() < 0 or idx.max() >= self.n_worlds):
            raise ConfigError(f"reset: world indices must be in 0..{self.n_worlds - 1}")
        if not (np.isfinite(poses).all() and np.isfinite(state).all()):
            raise ConfigError("reset: robots and balls must be finite")
        if not self._ready and len(np.unique(idx)) < self.n_worlds:
            raise ConfigError(
                f"reset: the first reset must start all {self.n_worlds} worlds, got {k}"
            )
        self.pose[idx] = poses
        self.ball[idx] = state
        self._bias[idx] = 0.0
        self.steps[idx] = 0
        rad = self.config.ball.radius_m
        self._scored[idx] = [self.field.scored(x, y, rad) for x, y in state[:, :2]]
        self._ready = True

    def _set_threads(self) -> None:
        numba.set_num_threads(self.threads or numba.config.NUMBA_NUM_THREADS)

    def _require_reset(self) -> None:
        if not self._ready:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step() or observe()")

    def step(self, actions: ArrayLike) -> BatchEvents:
        """Advance every world by one control step.

        Args:
            actions: Action index per world and robot, shape (N, R) (or (N,) with R = 1),
                indices into :data:`cvarl.shared.actions.ACTION_TABLE`.

        Returns:
            The step's events; the arrays are overwritten by the next step.

        Raises:
            IndexError: If an action index is not in 0..6.
            ConfigError: If ``actions`` has the wrong shape.
        """
        self._require_reset()
        a = np.asarray(actions, dtype=np.int64)
        if a.ndim == 1 and self.n_robots == 1:
            a = a.reshape(-1, 1)
        if a.shape != (self.n_worlds, self.n_robots):
            raise ConfigError(
                f"step: actions: expected shape ({self.n_worlds}, {self.n_robots}), got {a.shape}"
            )
        if a.size and (a.min() < 0 or a.max() >= len(ACTION_TABLE)):
            bad = a[(a < 0) | (a >= len(ACTION_TABLE))][0]
            raise IndexError(f"step: action {bad}: expected 0..{len(ACTION_TABLE) - 1}")
        e = self.events
        self._set_threads()
        step_worlds(
            self._geometry,
            self._segments,
            self._motion,
            self.pose,
            self.ball,
            self._bias,
            self._scored,
            np.ascontiguousarray(a),
            self._contacts,
            self._robot_work,
            e.goal,
            e.ball_out,
            e.touches,
            e.blocked,
            e.collided,
        )
        self.steps += 1
        return e

    def observe(
        self,
        robot: int = 0,
        objects: Sequence[str] = OBJECTS,
        other: int | None = None,
        index: NDArray[np.int64] | None = None,
    ) -> NDArray[np.float64]:
        """Return every world's features seen by robot ``robot``: shape (N, 17), px.

        Args:
            robot: The observing robot.
            objects: Which of ball, goal, line, robot to compute (the others stay NaN).
            other: The robot observed as "robot" (and occluding the ball); default the
                lowest other index, as :meth:`World.default_other
                <cvarl.sim.world.World.default_other>`.
            index: Only these worlds' rows are computed (default: every world).

        Returns:
            Rows with the columns of :data:`COLUMNS`, NaN where not visible; the array is
            overwritten by the next call.

        Raises:
            KeyError: If an object name is unknown.
            IndexError: If ``robot`` or ``other`` is not a robot index.
        """
        self._require_reset()
        key = tuple(objects)
        want = self._want.get(key)
        if want is None:
            unknown = sorted(set(key) - set(OBJECTS))
            if unknown:
                raise KeyError(f"objects: {unknown}: expected some of {OBJECTS}")
            want = self._want[key] = np.array([name in key for name in OBJECTS])
        if other is None:
            other = next((i for i in range(self.n_robots) if i != robot), -1)
        for name, value in (("robot", robot), ("other", other)):
            if not -1 <= value < self.n_robots or (name == "robot" and value < 0):
                raise IndexError(f"observe: {name} {value}: expected 0..{self.n_robots - 1}")
        self._set_threads()
        observe_worlds(
            self._camera,
            self._goal_loop,
            self._line,
            self._box,
            self.config.ball.radius_m,
            self.pose,
            self.ball,
            robot,
            other,
            want,
            self._all if index is None else np.asarray(index, dtype=np.int64),
            self.rows,
        )
        if self._noise_px > 0:
            rows = self.rows if index is None else self.rows[index]
            rows += self._rng.normal(0.0, self._noise_px, rows.shape)
            if index is not None:
                self.rows[index] = rows
        return self.rows

    def truth(self, world: int, robot: int = 0, other: int | None = None) -> dict[str, object]:
        """Return world ``world``'s true state from robot ``robot``'s view, as World.truth."""
        self._require_reset()
        return self._truths(slice(world, world + 1), robot, other)[0]

    def truths(
        self,
        robot: int = 0,
        other: int | None = None,
        index: NDArray[np.int64] | None = None,
    ) -> list[dict[str, object]]:
        """Return the worlds' true states from robot ``robot``'s view (:meth:`truth`).

        Args:
            robot: The robot whose view.
            other: The robot seen as "other"; default the lowest other index.
            index: Only these worlds, in this order (default every world).
        """
        self._require_reset()
        return self._truths(slice(None) if index is None else index, robot, other)

    def _truths(
        self, worlds: slice | NDArray[np.int64], robot: int, other: int | None
    ) -> list[dict[str, object]]:
        if other is None:
            other = next((i for i in range(self.n_robots) if i != robot), None)
        poses, balls = self.pose[worlds].tolist(), self.ball[worlds].tolist()
        return [
            {
                "pose": tuple(pose[robot]),
                "ball": tuple(ball),
                "other": None if other is None else tuple(pose[other]),
                "goal": self.goal_truth,
                "step": step,
            }
            for pose, ball, step in zip(poses, balls, self.steps[worlds].tolist(), strict=True)
        ]
