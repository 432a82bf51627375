"""Data collection for CVA identification: a learner exploring with held random actions.

The paper's Table 1 identifies a model per object (line, goal, ball, a random-walk robot, a
move-to-the-ball robot) from what a learner sees while it explores. :func:`collect` runs
exactly that: robot 0 takes random actions held for random durations
(:class:`~cvarl.sim.behaviors.RandomHeld`), optionally with a second robot scripted as
``other``, and records per step::

    data = collect(20_000, seed=0, other="move_to_ball", hold_steps=(3, 15))
    data.u          # (N, 2) float64: (v, phi) of the action applied at step t
    data.actions    # (N,) int64: its index into ACTION_TABLE
    data.y["ball"]  # (N, 2) float64 features seen at step t, before that action; NaN rows
                    # where not visible (also "goal" (N, 8), "line" (N, 4), "robot" (N, 3))
    data.episode    # (N,) int64 episode ids; windows must not span two
    data.truth["pose"], data.truth["ball"], data.truth["other"]   # (N, 3), (N, 4), (N, 3)

An episode resets the world after ``collect.episode_steps`` steps, on a goal, or when the
ball touches a wall (``ball_out``), so the learner stays near the action. The ball is kept
moving: it starts each episode rolling, the learner kicks it by driving into it, and after
``collect.relaunch_after_rest_steps`` at rest it is re-launched in a random direction (a
referee's nudge), so the ball's dynamics stay identifiable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.shared.features import FEATURE_NAMES
from cvarl.sim.behaviors import RandomHeld, make_behavior
from cvarl.sim.config import SimConfig
from cvarl.sim.world import OBJECTS, World

__all__ = ["Collected", "collect"]

_MARGIN_M = 0.4


@dataclass(frozen=True)
class Collected:
    """Inputs, outputs, episode ids and ground truth of one collection run.

    Attributes:
        u: (N, 2) float64, (v, phi) of the action applied at step t.
        actions: (N,) int64 action indices.
        y: Object name -> (N, q) float64 image features in pixels seen at step t before
            the action; NaN rows where the object was not visible.
        episode: (N,) int64 episode ids.
        truth: ``pose`` (N, 3) learner x_m, y_m, heading_rad; ``ball`` (N, 4) x_m, y_m,
            vx_mps, vy_mps; ``other`` (N, 3) the other robot's pose (NaN without one).
    """

    u: NDArray[np.float64]
    actions: NDArray[np.int64]
    y: dict[str, NDArray[np.float64]]
    episode: NDArray[np.int64]
    truth: dict[str, NDArray[np.float64]]

    def save(self, path: str | Path) -> None:
        """Write the data to an ``.npz`` file (keys ``u``, ``actions``, ``y_<name>``, ...)."""
        arrays = {"u": self.u, "actions": self.actions, "episode": self.episode}
        arrays.update({f"y_{k}": v for k, v in self.y.items()})
        arrays.update({f"truth_{k}": v for k, v in self.truth.items()})
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Collected:
        """Read data written by :meth:`save`."""
        with np.load(path) as f:
            return cls(
                u=f["u"],
                actions=f["actions"],
                episode=f["episode"],
                y={k[2:]: f[k] for k in f.files if k.startswith("y_")},
                truth={k[6:]: f[k] for k in f.files if k.startswith("truth_")},
            )


def collect(
    n_steps: int,
    *,
    seed: int,
    other: str | None = "random_walk",
    hold_steps: tuple[int, int] = (3, 15),
    config: SimConfig | None = None,
    objects: tuple[str, ...] | None = None,
) -> Collected:
    """Run the exploring learner for ``n_steps`` control steps and record (u, y).

    Args:
        n_steps: Number of rows N (>= 1).
        seed: Seeds the starts, the learner's actions and the other robot.
        other: Behaviour of a second robot (a name from
            :data:`cvarl.sim.behaviors.BEHAVIORS`, e.g. ``"random_walk"`` or
            ``"move_to_ball"``), or ``None`` for no second robot.
        hold_steps: (lo, hi) steps each random action is held, inclusive.
        config: Simulator settings; default :class:`~cvarl.sim.config.SimConfig`.
        objects: Objects to record; default ball, goal, line, plus robot with ``other``.

    Returns:
        The collected data.

    Raises:
        ConfigError: If ``n_steps`` < 1, ``other`` is unknown, or ``objects`` names an
            unknown object (or ``robot`` without ``other``).
    """
    if n_steps < 1:
        raise ConfigError(f"n_steps: expected >= 1, got {n_steps}")
    config = config or SimConfig()
    if objects is None:
        objects = ("ball", "goal", "line", "robot") if other else ("ball", "goal", "line")
    bad = [o for o in objects if o not in OBJECTS or (o == "robot" and not other)]
    if bad:
        raise ConfigError(
            f"objects: cannot record {bad}; expected some of {OBJECTS} ('robot' needs other)"
        )
    rng = np.random.default_rng(seed)
    world = World(config, n_robots=2 if other else 1)
    learner = RandomHeld(hold_steps=hold_steps)
    learner.reset(int(rng.integers(2**31 - 1)))
    agent = make_behavior(other, config) if other else None
    cc = config.collect

    seen: dict[str, list[tuple[float, ...] | None]] = {name: [] for name in objects}
    actions: list[int] = []
    episode: list[int] = []
    poses: list[tuple[float, float, float]] = []
    balls: list[tuple[float, float, float, float]] = []
    others: list[tuple[float, float, float]] = []

    episode_id, t_episode, at_rest = -1, cc.episode_steps, 0
    for _ in range(n_steps):
        if t_episode >= cc.episode_steps:
            episode_id += 1
            t_episode, at_rest = 0, 0
            _start(world, rng, config, two=agent is not None)
            if agent is not None:
                agent.reset(int(rng.integers(2**31 - 1)))
        for name, value in world.observe_tuples(0, objects).items():
            seen[name].append(value)
        poses.append(world.robot_pose(0))
        ball = world.ball_state()
        balls.append(ball)
        commands = {0: learner.act()}
        if agent is not None:
            others.append(world.robot_pose(1))
            commands[1] = agent.act(world.truth(1))
        actions.append(commands[0])
        episode.append(episode_id)
        events = world.step(commands)
        t_episode += 1
        at_rest = at_rest + 1 if ball[2] == 0.0 and ball[3] == 0.0 else 0
        if events.goal or events.ball_out:
            t_episode = cc.episode_steps
        elif at_rest >= cc.relaunch_after_rest_steps:
            world.set_ball((ball[0], ball[1], *_launch(rng, cc.launch_speed_mps)))
            at_rest = 0
    index = np.asarray(actions, dtype=np.int64)
    return Collected(
        u=np.asarray(ACTION_TABLE, dtype=np.float64)[index],
        actions=index,
        y={name: _rows(values, len(FEATURE_NAMES[name])) for name, values in seen.items()},
        episode=np.asarray(episode, dtype=np.int64),
        truth={
            "pose": np.asarray(poses, dtype=np.float64),
            "ball": np.asarray(balls, dtype=np.float64),
            "other": np.asarray(others, dtype=np.float64).reshape(-1, 3)
            if others
            else np.full((n_steps, 3), np.nan),
        },
    )


def _rows(values: list[tuple[float, ...] | None], q: int) -> NDArray[np.float64]:
    """Stack per-step features into (N, q), NaN rows where ``None``."""
    nan_row = (math.nan,) * q
    return np.asarray([nan_row if v is None else v for v in values], dtype=np.float64).reshape(
        -1, q
    )


def _launch(rng: np.random.Generator, speed_mps: tuple[float, float]) -> tuple[float, float]:
    speed, angle = rng.uniform(*speed_mps), rng.uniform(-math.pi, math.pi)
    return speed * math.cos(angle), speed * math.sin(angle)


def _start(world: World, rng: np.random.Generator, config: SimConfig, *, two: bool) -> None:
    """Reset ``world``: the learner in the goal's half facing it roughly, the ball ahead."""
    field, cc = world.field, config.collect
    for _ in range(1000):
        lx = rng.uniform(-1.0, field.half_length_m - 1.5)
        ly = rng.uniform(-field.half_width_m + 1.0, field.half_width_m - 1.0)
        heading = math.atan2(-ly, field.half_length_m - lx) + rng.uniform(-0.8, 0.8)
        ahead, off = rng.uniform(*cc.ball_ahead_m), rng.uniform(-0.4, 0.4)
        bx, by = lx + ahead * math.cos(heading + off), ly + ahead * math.sin(heading + off)
        points = [(lx, ly), (bx, by)]
        robots = [(lx, ly, heading)]
        if two:
            dist, off = rng.uniform(1.0, 2.5), rng.uniform(-0.6, 0.6)
            ox, oy = lx + dist * math.cos(heading + off), ly + dist * math.sin(heading + off)
            points.append((ox, oy))
            robots.append((ox, oy, rng.uniform(-math.pi, math.pi)))
            if math.hypot(ox - bx, oy - by) < 0.5:
                continue
        if all(field.inside(x, y, _MARGIN_M) for x, y in points):
            world.reset(robots=robots, ball=(bx, by, *_launch(rng, cc.launch_speed_mps)))
            return
    raise RuntimeError("collect: no start inside the field in 1000 draws; check the field size")
