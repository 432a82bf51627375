"""Gymnasium envs: the paper's shooting and passing tasks, single-learner views of a World.

Registered on ``import cvarl.sim``:

- ``cvarl/Shoot-v0``: the learner (robot 0), the ball and the goal. The ball starts
  rolling slowly across in front of the learner ("passed back"; starts from
  :class:`~cvarl.sim.config.ShootStarts`). Reward 1 and termination on a goal;
  termination with 0 when the ball touches a wall outside the mouth (``ball_out``).
  Observed objects: ball, goal, line.
- ``cvarl/Pass-v0``: the learner, the ball and a moving receiver (robot 1, scripted by
  ``env.receiver_behavior``). Reward 1 and termination when the ball, once the learner
  has touched it, reaches the receiver still rolling at it (``pass``: the ball's velocity
  just before the contact points at the receiver; a receiver that drives into a still
  ball has not been passed to); -0.8 and termination
  when the learner, driving (v != 0), collides with the receiver (``collision``; a
  receiver bumping into a stopped learner is put back and play goes on); ``ball_out``
  ends it with 0. Observed objects: ball, robot.
- ``cvarl/PassMoving-v0``: Pass-v0 with ``env.receiver_behavior = "crossing"``: the
  receiver crosses the field side-on at 0.3-0.6 m/s (drawn per episode), turning back at
  the walls, so a pass must lead it (:class:`~cvarl.sim.behaviors.Crossing`). The paper's
  passing task, "shooting a ball toward the moving goal"; Pass-v0's patrol moves too
  little in a pass's flight for the receiver's velocity to matter.

Both truncate after ``env.max_steps`` control steps (``timeout``). Actions: Discrete(7),
indices into :data:`cvarl.shared.actions.ACTION_TABLE`. Observation: a dict per object,
``{"visible": 0 or 1, "features": float64 (q,)}`` in image pixels in the order of
:data:`cvarl.shared.features.FEATURE_NAMES` (zeros when not visible: a Box cannot hold
NaN). For learners, ``env.unwrapped.features()`` returns the same as object name ->
float64 vector with a NaN row when not visible, without recomputing anything.

``info`` carries ground truth: ``pose`` (learner x_m, y_m, heading_rad), ``ball``
(x_m, y_m, vx_mps, vy_mps), ``other`` (the receiver's pose, or ``None``), ``goal``
(x_m, y_left_m, y_right_m, height_m, depth_m), ``step``, ``touched`` (the learner has
touched the ball this episode) and ``event``: ``None``, ``"goal"``, ``"pass"``,
``"collision"``, ``"ball_out"`` or ``"timeout"``.

``reset(seed=..., options={"difficulty": d})`` draws the start from the easy (d = 0, near
the goal or the receiver) and default (d = 1, the default) distributions interpolated by d.
``render_mode="rgb_array"`` makes ``render()`` return the learner's camera frame (BGR).

Example:
    import gymnasium, cvarl.sim
    env = gymnasium.make("cvarl/Shoot-v0")
    obs, info = env.reset(seed=0, options={"difficulty": 0.5})
    obs, reward, terminated, truncated, info = env.step(0)
    y = env.unwrapped.features()   # {"ball": (2,), "goal": (8,), "line": (4,)}
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.features import FEATURE_NAMES
from cvarl.sim.behaviors import Behavior, make_behavior
from cvarl.sim.config import PassStarts, ShootStarts, SimConfig, interpolate_starts
from cvarl.sim.field import Field
from cvarl.sim.world import OBJECTS, StepEvents, World, features_to_arrays

__all__ = [
    "PassEnv",
    "PassMovingEnv",
    "ShootEnv",
    "SoccerEnv",
    "ball_rolling_at",
    "draw_pass_start",
    "draw_shoot_start",
    "receiver_facing",
    "register_envs",
]

_MARGIN_M = 0.35
_MAX_TRIES = 1000
#: A pass is a ball rolling at the receiver at least this fast (before the contact).
_PASS_SPEED_MPS = 0.05
#: Slack of the observation bounds: clipped coordinates land on the border up to rounding.
_ROUNDING_PX = 1e-3


def _feature_bounds(name: str, width_px: int, height_px: int) -> tuple[NDArray, NDArray]:
    """Return the Box bounds of an object's features: the image, padded for rounding."""
    lo, x_hi, y_hi = (
        -0.5 - _ROUNDING_PX,
        width_px - 0.5 + _ROUNDING_PX,
        height_px - 0.5 + _ROUNDING_PX,
    )
    if name == "robot":
        return np.array([lo, 0.0, 0.0]), np.array([x_hi, width_px + 1.0, height_px + 1.0])
    n = len(FEATURE_NAMES[name]) // 2
    return np.array([lo, lo] * n), np.array([x_hi, y_hi] * n)


Start = tuple[list[tuple[float, float, float]], tuple[float, float, float, float]]


def _uniform(rng: np.random.Generator, pair: tuple[float, float]) -> float:
    return float(rng.uniform(pair[0], pair[1]))


def _inside(field: Field, *points: tuple[float, float]) -> bool:
    return all(field.inside(x, y, _MARGIN_M) for x, y in points)


def draw_shoot_start(
    rng: np.random.Generator, field: Field, config: SimConfig, difficulty: float
) -> Start:
    """Draw a ``cvarl/Shoot-v0`` start: the learner's pose and the ball's state.

    The one definition of the shooting starts; the env and the batched world both call it.

    Args:
        rng: The episode's generator (the env's ``np_random``).
        field: The field the start must lie inside.
        config: Simulator settings (its ``starts.shoot_easy`` and ``starts.shoot_default``).
        difficulty: d in [0, 1] between the easy and the default starts.

    Returns:
        ``([(x_m, y_m, heading_rad)], (x_m, y_m, vx_mps, vy_mps))``.

    Raises:
        RuntimeError: If no draw lies inside the field in ``_MAX_TRIES`` tries.
    """
    starts = config.starts
    s: ShootStarts = interpolate_starts(starts.shoot_easy, starts.shoot_default, difficulty)
    gx = field.half_length_m
    for _ in range(_MAX_TRIES):
        dist, bearing = _uniform(rng, s.ball_distance_m), _uniform(rng, s.ball_bearing_rad)
        side = 1.0 if rng.random() < 0.5 else -1.0
        bx, by = gx - dist * math.cos(bearing), side * dist * math.sin(bearing)
        ex, ey = (gx - bx) / dist, -by / dist
        nx, ny = -ey, ex
        behind, offset = _uniform(rng, s.robot_behind_m), _uniform(rng, s.robot_side_m)
        rx, ry = bx - behind * ex + offset * nx, by - behind * ey + offset * ny
        heading = math.atan2(by - ry, bx - rx) + _uniform(rng, s.heading_error_rad)
        speed, cross = _uniform(rng, s.ball_speed_mps), _uniform(rng, s.ball_cross_rad)
        across = 1.0 if rng.random() < 0.5 else -1.0
        dx = math.cos(cross) * across * nx - math.sin(cross) * ex
        dy = math.cos(cross) * across * ny - math.sin(cross) * ey
        if _inside(field, (bx, by), (rx, ry)):
            return [(rx, ry, heading)], (bx, by, speed * dx, speed * dy)
    raise RuntimeError(f"starts.shoot: no start inside the field in {_MAX_TRIES} draws")


def draw_pass_start(
    rng: np.random.Generator,
    field: Field,
    config: SimConfig,
    difficulty: float,
    receiver_facing_rad: float,
) -> Start:
    """Draw a ``cvarl/Pass-v0`` start: the learner's and the receiver's poses and the ball.

    The one definition of the passing starts; the env and the batched world both call it.

    Args:
        rng: The episode's generator (the env's ``np_random``).
        field: The field the start must lie inside.
        config: Simulator settings (its ``starts.pass_easy`` and ``starts.pass_default``).
        difficulty: d in [0, 1] between the easy and the default starts.
        receiver_facing_rad: The receiver's heading relative to the learner-receiver line.

    Returns:
        ``([learner pose, receiver pose], (x_m, y_m, vx_mps, vy_mps))``.

    Raises:
        RuntimeError: If no draw lies inside the field in ``_MAX_TRIES`` tries.
    """
    starts = config.starts
    s: PassStarts = interpolate_starts(starts.pass_easy, starts.pass_default, difficulty)
    f = field
    for _ in range(_MAX_TRIES):
        lx = _uniform(rng, (-f.half_length_m + 1.0, f.half_length_m - 1.0))
        ly = _uniform(rng, (-f.half_width_m + 1.0, f.half_width_m - 1.0))
        direction = _uniform(rng, (-math.pi, math.pi))
        dist = _uniform(rng, s.receiver_distance_m)
        ox, oy = lx + dist * math.cos(direction), ly + dist * math.sin(direction)
        frac, side = _uniform(rng, s.ball_fraction), _uniform(rng, s.ball_side_m)
        nx, ny = -math.sin(direction), math.cos(direction)
        bx = lx + frac * (ox - lx) + side * nx
        by = ly + frac * (oy - ly) + side * ny
        heading = math.atan2(by - ly, bx - lx) + _uniform(rng, s.heading_error_rad)
        speed, angle = _uniform(rng, s.ball_speed_mps), _uniform(rng, (-math.pi, math.pi))
        if _inside(field, (lx, ly), (ox, oy), (bx, by)):
            robots = [(lx, ly, heading), (ox, oy, direction + receiver_facing_rad)]
            return robots, (bx, by, speed * math.cos(angle), speed * math.sin(angle))
    raise RuntimeError(f"starts.pass: no start inside the field in {_MAX_TRIES} draws")


def receiver_facing(config: SimConfig) -> float:
    """Return the Pass receiver's start heading relative to the learner-receiver line.

    A patrolling or crossing receiver starts side-on, so it crosses the line of the pass;
    any other receiver starts facing the learner.
    """
    return math.pi / 2 if config.env.receiver_behavior in ("patrol", "crossing") else math.pi


def ball_rolling_at(
    ball_before: Sequence[float], x_m: float | NDArray, y_m: float | NDArray
) -> bool | NDArray[np.bool_]:
    """Whether a ball, before a step's contact, rolled at (x_m, y_m) fast enough to pass.

    The ball's velocity before the step is what the pass gave it; after the contact it
    is whatever the receiver's push made of it, so a receiver driving into a ball that
    lies still (or rolls away) is not a pass. Works on floats and on arrays alike.
    """
    bx, by, vx, vy = ball_before
    dx, dy = x_m - bx, y_m - by
    return vx * dx + vy * dy >= _PASS_SPEED_MPS * np.hypot(dx, dy)


class SoccerEnv(gym.Env, abc.ABC):
    """The shared machinery of the single-learner envs (the learner is robot 0).

    Args:
        config: Simulator settings; default :class:`~cvarl.sim.config.SimConfig`.
        render_mode: ``None`` or ``"rgb_array"``.
        objects: Objects the learner observes; default the task's.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 30}
    task_objects: ClassVar[tuple[str, ...]] = OBJECTS
    n_robots: ClassVar[int] = 1

    def __init__(
        self,
        config: SimConfig | None = None,
        render_mode: str | None = None,
        objects: Sequence[str] | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.config = config or SimConfig()
        self.render_mode = render_mode
        self.objects = tuple(objects) if objects is not None else self.task_objects
        unknown = sorted(set(self.objects) - set(OBJECTS))
        if unknown:
            raise ValueError(f"objects: unknown {unknown}; expected some of {OBJECTS}")
        self.world = World(self.config, n_robots=self.n_robots)
        cam = self.config.camera
        self._bounds = {n: _feature_bounds(n, cam.width_px, cam.height_px) for n in self.objects}
        self._clip = cam.noise_px > 0
        self.observation_space = spaces.Dict(
            {
                name: spaces.Dict(
                    {
                        "visible": spaces.Discrete(2),
                        "features": spaces.Box(lo, hi, dtype=np.float64),
                    }
                )
                for name, (lo, hi) in self._bounds.items()
            }
        )
        self.action_space = spaces.Discrete(len(ACTION_TABLE))
        self._zeros = {name: (0.0,) * len(FEATURE_NAMES[name]) for name in self.objects}
        self._feats: dict[str, tuple[float, ...] | None] = {}
        self._touched = False
        self._done = False
        self._action = 3
        self._commands: dict[int, int] = {}

    # -- task hooks -------------------------------------------------------------------------

    @abc.abstractmethod
    def _sample_start(
        self, difficulty: float
    ) -> tuple[list[tuple[float, float, float]], tuple[float, float, float, float]]:
        """Draw robot poses and the ball state for a start at ``difficulty``."""

    @abc.abstractmethod
    def _judge(self, events: StepEvents) -> tuple[float, str | None]:
        """Return the step's reward and terminal event (``None``: the episode goes on)."""

    def _others_act(self) -> dict[int, int]:
        """Return the scripted robots' commands (none in the base)."""
        return {}

    # -- gymnasium API ----------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
        """Start an episode; ``options={"difficulty": d}`` with d in [0, 1] (default 1)."""
        super().reset(seed=seed)
        robots, ball = self._sample_start(_difficulty_option(options))
        self.world.reset(robots=robots, ball=ball, seed=self._world_seed())
        self._reset_others()
        self._touched = False
        self._done = False
        self._feats = self.world.observe_tuples(0, self.objects)
        return self._obs(), self._info(None)

    def _reset_others(self) -> None:
        """Reset the scripted robots' behaviours (none in the base)."""

    def _world_seed(self) -> int:
        """Return the seed of the world's pixel noise for the episode being reset."""
        return int(self.np_random.integers(2**31 - 1))

    def step(
        self, action: int
    ) -> tuple[dict[str, dict[str, Any]], float, bool, bool, dict[str, Any]]:
        """Apply one action for one control step (1 / control_hz seconds)."""
        if self._done:
            raise RuntimeError(f"{type(self).__name__}: episode is over; call reset()")
        self._action = int(action)
        commands = self._others_act()
        commands[0] = self._action
        self._commands = commands
        self._ball_before = self.world.ball_state()
        events = self.world.step(commands)
        if 0 in events.touches:
            self._touched = True
        reward, event = self._judge(events)
        terminated = event is not None
        truncated = not terminated and self.world.steps >= self.config.env.max_steps
        if truncated:
            event = "timeout"
        self._done = terminated or truncated
        self._feats = self.world.observe_tuples(0, self.objects)
        return self._obs(), reward, terminated, truncated, self._info(event)

    def features(self) -> dict[str, NDArray[np.float64]]:
        """Return the learner's current features: name -> float64 (q,), NaN when not visible."""
        return features_to_arrays(self._feats)

    def render(self) -> NDArray[np.uint8] | None:
        """Return the learner's camera frame (BGR uint8, H x W x 3) in ``rgb_array`` mode."""
        if self.render_mode != "rgb_array":
            return None
        return self.world.render(0)

    def _obs(self) -> dict[str, dict[str, Any]]:
        obs = {}
        for name, feats in self._feats.items():
            if feats is None:
                obs[name] = {"visible": 0, "features": np.array(self._zeros[name])}
            else:
                arr = np.array(feats)
                if self._clip:
                    lo, hi = self._bounds[name]
                    arr = np.clip(arr, lo, hi)
                obs[name] = {"visible": 1, "features": arr}
        return obs

    def _info(self, event: str | None) -> dict[str, Any]:
        info = self.world.truth(0)
        info["event"] = event
        info["touched"] = self._touched
        return info


class ShootEnv(SoccerEnv):
    """``cvarl/Shoot-v0``: shoot a slowly rolling ball into the goal (reward 1)."""

    task_objects: ClassVar[tuple[str, ...]] = ("ball", "goal", "line")
    n_robots: ClassVar[int] = 1

    def _sample_start(
        self, difficulty: float
    ) -> tuple[list[tuple[float, float, float]], tuple[float, float, float, float]]:
        return draw_shoot_start(self.np_random, self.world.field, self.config, difficulty)

    def _judge(self, events: StepEvents) -> tuple[float, str | None]:
        if events.goal:
            return 1.0, "goal"
        if events.ball_out:
            return 0.0, "ball_out"
        return 0.0, None


class PassEnv(SoccerEnv):
    """``cvarl/Pass-v0``: kick the ball into a moving receiver (1), avoid hitting it (-0.8)."""

    task_objects: ClassVar[tuple[str, ...]] = ("ball", "robot")
    n_robots: ClassVar[int] = 2
    #: The receiver's behaviour; ``None``: the config's ``env.receiver_behavior``.
    receiver_behavior: ClassVar[str | None] = None

    def __init__(
        self,
        config: SimConfig | None = None,
        render_mode: str | None = None,
        objects: Sequence[str] | None = None,
    ) -> None:
        config = config or SimConfig()
        if self.receiver_behavior is not None:
            config = config.with_receiver(self.receiver_behavior)
        super().__init__(config, render_mode, objects)
        self.receiver: Behavior = make_behavior(self.config.env.receiver_behavior, self.config)
        self._receiver_facing = receiver_facing(self.config)

    def _reset_others(self) -> None:
        self.receiver.reset(int(self.np_random.integers(2**31 - 1)))

    def _others_act(self) -> dict[int, int]:
        return {1: self.receiver.act(self.world.truth(1))}

    def _sample_start(
        self, difficulty: float
    ) -> tuple[list[tuple[float, float, float]], tuple[float, float, float, float]]:
        return draw_pass_start(
            self.np_random, self.world.field, self.config, difficulty, self._receiver_facing
        )

    def _rolling_to_receiver(self) -> bool:
        """Whether the ball, before this step's contact, rolled at the receiver fast enough."""
        rx, ry, _ = self.world.robot_pose(1)
        return bool(ball_rolling_at(self._ball_before, rx, ry))

    def _judge(self, events: StepEvents) -> tuple[float, str | None]:
        if ACTION_TABLE[self._action][0] != 0 and any(0 in pair for pair in events.collisions):
            return -0.8, "collision"
        if self._touched and 1 in events.touches and self._rolling_to_receiver():
            return 1.0, "pass"
        if events.ball_out:
            return 0.0, "ball_out"
        return 0.0, None


class PassMovingEnv(PassEnv):
    """``cvarl/PassMoving-v0``: pass to a receiver crossing the field (a pass must lead it).

    Pass-v0 with ``env.receiver_behavior = "crossing"`` whatever the given config says
    (``self.config`` is the config played).
    """

    receiver_behavior: ClassVar[str | None] = "crossing"


def _difficulty_option(options: Mapping[str, Any] | None) -> float:
    """Return ``options["difficulty"]`` (default 1), refusing any other option.

    Raises:
        ValueError: If ``options`` holds another key.
    """
    options = dict(options or {})
    difficulty = float(options.pop("difficulty", 1.0))
    if options:
        raise ValueError(f"options: unknown {sorted(options)}; expected 'difficulty'")
    return difficulty


def register_envs() -> None:
    """Register the envs with Gymnasium (idempotent).

    ``cvarl/Shoot-v0``, ``cvarl/Pass-v0`` (Table 2's single-task envs) and
    ``cvarl/PassMoving-v0`` (the moving-receiver pass), each with a vector entry point,
    the batched world (:mod:`cvarl.sim.batch_env`):
    ``gym.make_vec("cvarl/Shoot-v0", num_envs=N, vectorization_mode="vector_entry_point")``;
    and the fleet's game seen by its passer and by its shooter (:mod:`cvarl.sim.fleet_game`).
    """
    entries = {
        "cvarl/Shoot-v0": ("cvarl.sim.envs:ShootEnv", "cvarl.sim.batch_env:BatchShootEnv", {}),
        "cvarl/Pass-v0": ("cvarl.sim.envs:PassEnv", "cvarl.sim.batch_env:BatchPassEnv", {}),
        "cvarl/PassMoving-v0": (
            "cvarl.sim.envs:PassMovingEnv",
            "cvarl.sim.batch_env:BatchPassMovingEnv",
            {},
        ),
        "cvarl/FleetPass-v0": ("cvarl.sim.fleet_game:FleetGameEnv", None, {"role": "passer"}),
        "cvarl/FleetShoot-v0": ("cvarl.sim.fleet_game:FleetGameEnv", None, {"role": "shooter"}),
    }
    for env_id, (entry, vector_entry, kwargs) in entries.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id, entry_point=entry, vector_entry_point=vector_entry, kwargs=kwargs
            )
