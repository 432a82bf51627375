"""Gymnasium vector envs over the batched world: N shooting or passing episodes at once.

``cvarl/Shoot-v0`` and ``cvarl/Pass-v0`` each have a vector entry point here, so::

    import gymnasium as gym, cvarl.sim
    envs = gym.make_vec("cvarl/Shoot-v0", num_envs=1024, vectorization_mode="vector_entry_point")
    obs, infos = envs.reset(seed=0)           # env i is seeded seed + i
    obs, rewards, terminated, truncated, infos = envs.step(actions)   # actions (N,) in 0..6
    y = envs.unwrapped.features()             # {"ball": (N, 2), ...}, NaN rows = not visible

The task is the single env's (:mod:`cvarl.sim.envs`), built from the same definitions:
starts by :func:`~cvarl.sim.envs.draw_shoot_start` / :func:`~cvarl.sim.envs.draw_pass_start`
from a per-env generator drawn in the same order as the single env's ``np_random`` (env i
seeded s plays the episodes ``ShootEnv.reset(seed=s + i)`` then ``reset()`` again and again
would play), the receiver from :func:`~cvarl.sim.behaviors.make_behavior` (a patrol as
arrays through :func:`~cvarl.sim.behaviors.patrol_action`), the pass rule
:func:`~cvarl.sim.envs.ball_rolling_at`, and the rewards of ``ShootEnv._judge`` and
``PassEnv._judge``: goal 1; pass 1; a driving learner colliding with the receiver
``COLLISION_REWARD`` (-0.8); ball out 0; each ends the episode, ``env.max_steps``
truncates it.

Autoreset: ``metadata["autoreset_mode"]`` is ``AutoresetMode.SAME_STEP``: an env whose
episode ends is reset within the same ``step``; the observation returned is its new
episode's first, and ``infos["final_obs"]`` (the batched observation, valid where
``infos["_final_obs"]``) and ``infos["final_info"]`` hold the last one's;
:meth:`BatchSoccerEnv.final_features` gives the frames every env's step ended on (the
learner's s').

Observations are the single env's, batched: per object ``{"visible": (N,) int64,
"features": (N, q) float64}`` (zeros when not visible). ``infos`` holds arrays: ``pose``
(N, 3), ``ball`` (N, 4), ``other`` (N, 3, Pass only), ``step`` (N,), ``touched`` (N,),
and ``event`` (N,) int codes into :data:`EVENTS` of what ended the step (0: nothing;
kept for envs reset within the step). The curriculum is per env:
``reset(options={"difficulty": d})`` or :meth:`BatchSoccerEnv.set_difficulty` with a float
or an (N,) array; every later start of env i is drawn at ``difficulty[i]``.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.sim.batch import COLUMNS, BatchWorld
from cvarl.sim.batch_kinematics import select
from cvarl.sim.batch_truth import BatchTruth, world_truth
from cvarl.sim.behaviors import (
    Behavior,
    Crossing,
    Patrol,
    crossing_action,
    make_behavior,
    patrol_action,
)
from cvarl.sim.config import SimConfig
from cvarl.sim.envs import (
    PassEnv,
    PassMovingEnv,
    ShootEnv,
    SoccerEnv,
    Start,
    ball_rolling_at,
    draw_pass_start,
    draw_shoot_start,
    receiver_facing,
)
from cvarl.sim.referee import COLLISION_REWARD

__all__ = [
    "DRIVES",
    "EVENTS",
    "BatchPassEnv",
    "BatchPassMovingEnv",
    "BatchShootEnv",
    "BatchSoccerEnv",
]

#: Event code -> name (``infos["event"]``); 0 is "nothing ended the step".
EVENTS: tuple[str | None, ...] = (None, "goal", "pass", "collision", "ball_out", "timeout")
_GOAL, _PASS, _COLLISION, _OUT, _TIMEOUT = 1, 2, 3, 4, 5
_SEED_HIGH = 2**31 - 1
#: Whether each action index drives (v != 0).
DRIVES = np.array([v != 0 for v, _ in ACTION_TABLE])


class BatchSoccerEnv(VectorEnv, abc.ABC):
    """N episodes of one task in a :class:`~cvarl.sim.batch.BatchWorld` (learner: robot 0).

    Args:
        num_envs: N, the number of episodes stepped together.
        config: Simulator settings; default :class:`~cvarl.sim.config.SimConfig`.
        objects: Objects the learner observes; default the task's.
        difficulty: Start difficulty of every env until changed (0..1).
        threads: Threads of the world's kernels (:class:`~cvarl.sim.batch.BatchWorld`).

    Raises:
        ConfigError: If ``num_envs`` < 1 or ``difficulty`` is outside [0, 1].
        ValueError: If an object name is unknown (as the single env).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": [],
    }
    single_env: ClassVar[type[SoccerEnv]]

    def __init__(
        self,
        num_envs: int = 1,
        config: SimConfig | None = None,
        objects: Sequence[str] | None = None,
        difficulty: float = 1.0,
        threads: int | None = 1,
    ) -> None:
        if num_envs < 1:
            raise ConfigError(f"num_envs: expected >= 1, got {num_envs}")
        single = self.single_env(config or SimConfig(), objects=objects)
        self.config = config = single.config
        self.objects = single.objects
        self.num_envs = num_envs
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._bounds = {
            name: (space["features"].low, space["features"].high)
            for name, space in self.single_observation_space.items()
        }
        self.world = BatchWorld(
            config, n_worlds=num_envs, n_robots=single.n_robots, threads=threads
        )
        self.field = self.world.field
        self._clip = config.camera.noise_px > 0
        self._max_steps = config.env.max_steps
        self.difficulty = np.ones(num_envs)
        self.set_difficulty(difficulty)
        self._rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self._commands = np.full((num_envs, single.n_robots), ACTION_TABLE.index((0, 0)))
        self._touched = np.zeros(num_envs, dtype=np.bool_)
        self._rows = self.world.rows
        self._final_rows = self._rows.copy()
        self._ready = False

    # -- task hooks -----------------------------------------------------------------------

    @abc.abstractmethod
    def _draw(self, i: int) -> Start:
        """Draw env i's next start from its generator (as the single env's reset does)."""

    def _reset_others(self, i: int, rng: np.random.Generator) -> None:
        """Reset env i's scripted robots (none in the base)."""

    def _others_act(self, commands: NDArray[np.int64]) -> None:
        """Write the scripted robots' actions into ``commands`` (none in the base)."""

    @abc.abstractmethod
    def _judge(
        self, actions: NDArray[np.int64], ball_before: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Return the step's rewards and event codes (0: the episode goes on)."""

    # -- the vector API -------------------------------------------------------------------

    def set_difficulty(self, difficulty: float | ArrayLike) -> None:
        """Set the start difficulty of every env (a float) or of each (an (N,) array).

        Raises:
            ConfigError: If a value is outside [0, 1] or the shape is neither () nor (N,).
        """
        d = np.asarray(difficulty, dtype=np.float64)
        if d.shape not in ((), (self.num_envs,)):
            raise ConfigError(
                f"difficulty: expected a float or shape ({self.num_envs},), got shape {d.shape}"
            )
        if not ((d >= 0.0) & (d <= 1.0)).all():
            raise ConfigError(f"options.difficulty: expected 0..1, got {difficulty!r}")
        self.difficulty[:] = d

    def reset(
        self,
        *,
        seed: int | Sequence[int] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[dict[str, dict[str, NDArray]], dict[str, Any]]:
        """Start every env's episode; ``seed`` seeds env i with seed + i (or seed[i]).

        ``options={"difficulty": d}`` (a float or an (N,) array) sets the difficulty.

        Raises:
            ValueError: If ``options`` has another key or ``seed`` the wrong length.
        """
        options = dict(options or {})
        if "difficulty" in options:
            self.set_difficulty(options.pop("difficulty"))
        if options:
            raise ValueError(f"options: unknown {sorted(options)}; expected 'difficulty'")
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else seed
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: expected {self.num_envs} seeds, got {len(seeds)}")
            self._rngs = [seeding.np_random(int(s))[0] for s in seeds]
        self._restart(np.arange(self.num_envs))
        self._ready = True
        self.world.observe(0, self.objects)
        self._final_rows[:] = self._rows
        return self._obs(), self._info(np.zeros(self.num_envs, dtype=np.int64))

    def _restart(self, index: NDArray[np.int64]) -> None:
        robots, balls = [], []
        for i in index:
            start = self._draw(int(i))
            robots.append(start[0])
            balls.append(start[1])
            rng = self._rngs[i]
            rng.integers(_SEED_HIGH)  # the single env's draw of its world's noise seed
            self._reset_others(int(i), rng)
        self.world.reset(index, robots, balls)
        self._touched[index] = False

    def step(
        self, actions: ArrayLike
    ) -> tuple[
        dict[str, dict[str, NDArray]],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        dict[str, Any],
    ]:
        """Apply one action per env for one control step; reset the envs that end.

        Args:
            actions: Action index per env, shape (N,), in 0..6.

        Raises:
            RuntimeError: If called before :meth:`reset`.
            IndexError: If an action is not in 0..6.
            ConfigError: If ``actions`` is not of shape (N,).
        """
        if not self._ready:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step()")
        a = np.asarray(actions, dtype=np.int64)
        if a.shape != (self.num_envs,):
            raise ConfigError(f"actions: expected shape ({self.num_envs},), got {a.shape}")
        commands = self._commands
        commands[:, 0] = a
        self._others_act(commands)
        ball_before = self.world.ball.copy()
        events = self.world.step(commands)
        self._touched |= events.touches[:, 0]
        rewards, codes = self._judge(a, ball_before)
        terminated = codes != 0
        truncated = ~terminated & (self.world.steps >= self._max_steps)
        codes[truncated] = _TIMEOUT
        self.world.observe(0, self.objects)
        obs = self._obs()
        infos = self._info(codes)
        done = terminated | truncated
        self._final_rows[:] = self._rows
        if done.any():
            index = np.flatnonzero(done)
            infos["final_obs"], infos["_final_obs"] = obs, done
            infos["final_info"], infos["_final_info"] = infos.copy(), done
            self._restart(index)
            self.world.observe(0, self.objects, index=index)
            obs = self._obs()
            infos.update(self._info(codes))
        return obs, rewards, terminated, truncated, infos

    def features(self) -> dict[str, NDArray[np.float64]]:
        """Return every env's current features: name -> (N, q) px, NaN rows when not visible."""
        return {name: self._rows[:, COLUMNS[name]].copy() for name in self.objects}

    def final_features(self) -> dict[str, NDArray[np.float64]]:
        """Return the features the last step ended on: for a learner's s'.

        An env whose episode the step ended has its episode's last frame here (its
        :meth:`features` are already the new episode's first); the others have their
        current frame.
        """
        return {name: self._final_rows[:, COLUMNS[name]].copy() for name in self.objects}

    def truth(self, i: int) -> dict[str, Any]:
        """Return env i's ground truth as the single env's ``info`` (without ``event``)."""
        truth = self.world.truth(i)
        truth["touched"] = bool(self._touched[i])
        return truth

    def truths(self, index: NDArray[np.int64] | None = None) -> list[dict[str, Any]]:
        """Return the envs' :meth:`truth` in one pass (what a teacher acts on).

        Args:
            index: Only these envs, in this order (default every env).
        """
        truths = self.world.truths(index=index)
        touched = self._touched if index is None else self._touched[index]
        for truth, was in zip(truths, touched.tolist(), strict=True):
            truth["touched"] = was
        return truths

    def batch_truth(self, index: NDArray[np.int64] | None = None) -> BatchTruth:
        """Return the envs' :meth:`truths` as arrays (what a batched teacher acts on).

        Args:
            index: Only these envs, in this order (default every env).
        """
        touched = self._touched if index is None else self._touched[index]
        return world_truth(self.world, index=index, touched=touched.copy())

    def _obs(self) -> dict[str, dict[str, NDArray]]:
        obs = {}
        for name in self.objects:
            feats = self._rows[:, COLUMNS[name]]
            hidden = np.isnan(feats[:, 0])
            values = np.where(hidden[:, None], 0.0, feats)
            if self._clip:
                lo, hi = self._bounds[name]
                values = np.clip(values, lo, hi)
            obs[name] = {"visible": (~hidden).astype(np.int64), "features": values}
        return obs

    def _info(self, codes: NDArray[np.int64]) -> dict[str, Any]:
        w = self.world
        info = {
            "pose": w.pose[:, 0].copy(),
            "ball": w.ball.copy(),
            "step": w.steps.copy(),
            "touched": self._touched.copy(),
            "event": codes,
        }
        if w.n_robots > 1:
            info["other"] = w.pose[:, 1].copy()
        return info


class BatchShootEnv(BatchSoccerEnv):
    """N ``cvarl/Shoot-v0`` episodes: shoot a slowly rolling ball into the goal (reward 1)."""

    single_env = ShootEnv

    def _draw(self, i: int) -> Start:
        return draw_shoot_start(self._rngs[i], self.field, self.config, self.difficulty[i])

    def _judge(
        self, actions: NDArray[np.int64], ball_before: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        events = self.world.events
        codes = np.where(events.goal, _GOAL, np.where(events.ball_out, _OUT, 0))
        return events.goal.astype(np.float64), codes


class BatchPassEnv(BatchSoccerEnv):
    """N ``cvarl/Pass-v0`` episodes: kick the ball into a moving receiver (1), not it (-0.8).

    The receiver is ``env.receiver_behavior``: a patrol and a crossing receiver run as
    arrays; any other behaviour is called per env on its ground truth, as the single env
    calls it.
    """

    single_env = PassEnv

    def __init__(
        self,
        num_envs: int = 1,
        config: SimConfig | None = None,
        objects: Sequence[str] | None = None,
        difficulty: float = 1.0,
        threads: int | None = 1,
    ) -> None:
        super().__init__(num_envs, config, objects, difficulty, threads)
        name = self.config.env.receiver_behavior
        self._facing = receiver_facing(self.config)
        self._receivers: list[Behavior] = [
            make_behavior(name, self.config) for _ in range(num_envs)
        ]
        self._patrol = all(isinstance(b, Patrol) for b in self._receivers)
        self._crossing = all(isinstance(b, Crossing) for b in self._receivers)
        self._leg = np.ones(num_envs, dtype=np.int64)
        self._phase = np.zeros(num_envs, dtype=np.int64)
        self._fraction = np.ones(num_envs)
        self._direction = np.ones(num_envs)

    def _draw(self, i: int) -> Start:
        return draw_pass_start(
            self._rngs[i], self.field, self.config, self.difficulty[i], self._facing
        )

    def _reset_others(self, i: int, rng: np.random.Generator) -> None:
        receiver = self._receivers[i]
        receiver.reset(int(rng.integers(_SEED_HIGH)))
        if self._patrol:
            assert isinstance(receiver, Patrol)
            self._leg[i], self._phase[i] = receiver.drawn
        elif self._crossing:
            assert isinstance(receiver, Crossing)
            self._fraction[i], self._direction[i], self._phase[i] = receiver.drawn

    def _others_act(self, commands: NDArray[np.int64]) -> None:
        if self._patrol:
            commands[:, 1] = patrol_action(self._phase, self._leg)
            self._phase += 1
            return
        if self._crossing:
            x, y, heading = self.world.pose[:, 1].T
            commands[:, 1], self._direction = crossing_action(
                x, y, heading, self._direction, self._phase, self._fraction, self.field
            )
            self._phase += 1
            return
        for i, receiver in enumerate(self._receivers):
            commands[i, 1] = receiver.act(self.world.truth(i, robot=1))

    def _judge(
        self, actions: NDArray[np.int64], ball_before: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        events, receiver = self.world.events, self.world.pose[:, 1]
        collision = DRIVES[actions] & events.collided[:, 0]
        rolling = ball_rolling_at(ball_before.T, receiver[:, 0], receiver[:, 1])
        passed = self._touched & events.touches[:, 1] & rolling
        codes = select([collision, passed, events.ball_out], [_COLLISION, _PASS, _OUT], 0)
        rewards = select([collision, passed], [COLLISION_REWARD, 1.0], 0.0)
        return rewards, codes


class BatchPassMovingEnv(BatchPassEnv):
    """N ``cvarl/PassMoving-v0`` episodes: pass to a receiver crossing the field."""

    single_env = PassMovingEnv
