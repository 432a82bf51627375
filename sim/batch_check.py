"""Runs that check the batched world against the pymunk world, shared by tests and bench.

Each runner plays the same thing in either world (``kind`` = ``"pymunk"`` or
``"batched"``), from the same starts (start i is the single env's ``reset(seed=seed + i)``,
which is the batched env i's first start when it is reset with ``seed``):

- :func:`play_controller`: the hand-coded controller (``shooter`` or ``passer`` of
  :mod:`cvarl.sim.behaviors`) plays one episode per start; returns each episode's end.
- :func:`feature_trajectories`: every start under the same state-independent actions (a
  :class:`~cvarl.sim.behaviors.RandomHeld` explorer seeded per start) for a few steps;
  returns the features seen.
- :func:`explore`: exploring learners (held random actions) over many episodes, recorded
  as CVA's (u, y, episode) per object.

Example:
    ends = play_controller("batched", "shoot", 1000, seed=0)
    success = np.isin(ends, ("goal", "pass")).mean()
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.sim.batch_camera import COLUMNS, WIDTH
from cvarl.sim.batch_env import EVENTS, BatchPassEnv, BatchShootEnv, BatchSoccerEnv
from cvarl.sim.behaviors import RandomHeld, make_behavior
from cvarl.sim.config import SimConfig
from cvarl.sim.envs import PassEnv, ShootEnv, SoccerEnv

__all__ = ["CONTROLLERS", "SUCCESS", "explore", "feature_trajectories", "play_controller"]

#: Task -> the hand-coded controller's behaviour name.
CONTROLLERS = {"shoot": "shooter", "pass": "passer"}
#: Task -> the event that is a success.
SUCCESS = {"shoot": "goal", "pass": "pass"}
_SINGLE: dict[str, type[SoccerEnv]] = {"shoot": ShootEnv, "pass": PassEnv}
_BATCHED: dict[str, type[BatchSoccerEnv]] = {"shoot": BatchShootEnv, "pass": BatchPassEnv}
_STOP = ACTION_TABLE.index((0, 0))


def _check(kind: str, task: str) -> None:
    if kind not in ("pymunk", "batched"):
        raise ConfigError(f"kind: expected 'pymunk' or 'batched', got {kind!r}")
    if task not in _SINGLE:
        raise ConfigError(f"task: expected one of {sorted(_SINGLE)}, got {task!r}")


def _explorer_plan(n: int, n_steps: int, seed: int) -> NDArray[np.int64]:
    """Return n explorers' actions (RandomHeld seeded seed + i), shape (n, n_steps)."""
    plan = np.empty((n, n_steps), dtype=np.int64)
    for i in range(n):
        explorer = RandomHeld()
        explorer.reset(seed + i)
        plan[i] = [explorer.act() for _ in range(n_steps)]
    return plan


def play_controller(
    kind: str,
    task: str,
    n_starts: int,
    *,
    seed: int,
    config: SimConfig | None = None,
    controller: str | None = None,
) -> list[str]:
    """Play the task's hand-coded controller once from each of ``n_starts`` starts.

    Args:
        kind: ``"pymunk"`` or ``"batched"``.
        task: ``"shoot"`` or ``"pass"``.
        n_starts: Number of starts (episodes).
        seed: Start i is drawn with seed + i; the controller is reset with it too.
        config: Simulator settings (``env.receiver_behavior = "crossing"``: the moving
            receiver's pass, ``cvarl/PassMoving-v0``).
        controller: The behaviour that plays (a name in
            :data:`~cvarl.sim.behaviors.BEHAVIORS`); default the task's
            (:data:`CONTROLLERS`).

    Returns:
        Each episode's terminal event (``"goal"``, ``"pass"``, ``"ball_out"``, ...).

    Raises:
        ConfigError: If ``kind``, ``task`` or ``controller`` is unknown.
    """
    _check(kind, task)
    config = config or SimConfig()
    name = controller or CONTROLLERS[task]
    controllers = [make_behavior(name, config) for _ in range(n_starts)]
    for i, c in enumerate(controllers):
        c.reset(seed + i)
    if kind == "pymunk":
        env = _SINGLE[task](config)
        ends = []
        for i, controller in enumerate(controllers):
            _, info = env.reset(seed=seed + i)
            while True:
                _, _, terminated, truncated, info = env.step(controller.act(info))
                if terminated or truncated:
                    ends.append(info["event"])
                    break
        return ends
    envs = _BATCHED[task](num_envs=n_starts, config=config)
    envs.reset(seed=seed)
    codes = np.zeros(n_starts, dtype=np.int64)
    active = np.ones(n_starts, dtype=np.bool_)
    actions = np.full(n_starts, _STOP)
    while active.any():
        for i in np.flatnonzero(active):
            actions[i] = controllers[i].act(envs.truth(int(i)))
        _, _, terminated, truncated, infos = envs.step(actions)
        ended = active & (terminated | truncated)
        codes[ended] = infos["event"][ended]
        active &= ~ended
        actions[~active] = _STOP
    return [str(EVENTS[c]) for c in codes]


def feature_trajectories(
    kind: str,
    task: str,
    n_starts: int,
    n_steps: int,
    *,
    seed: int,
    config: SimConfig | None = None,
) -> NDArray[np.float64]:
    """Return the learner's features over the first steps of each start, same actions.

    The actions are a :class:`RandomHeld` explorer's (all 7, held 3-15 steps), seeded
    seed + i for start i: they do not depend on the state, so both worlds get the same.
    An episode that ends early leaves its later rows NaN.

    Returns:
        Features, shape (n_starts, n_steps + 1, 17) in the columns of
        :data:`cvarl.sim.batch_camera.COLUMNS` (row 0: the start).
    """
    _check(kind, task)
    config = config or SimConfig()
    plan = _explorer_plan(n_starts, n_steps, seed)
    out = np.full((n_starts, n_steps + 1, WIDTH), np.nan)
    if kind == "pymunk":
        env = _SINGLE[task](config)
        for i in range(n_starts):
            env.reset(seed=seed + i)
            for t in range(n_steps + 1):
                for name, y in env.features().items():
                    out[i, t, COLUMNS[name]] = y
                if t == n_steps:
                    break
                _, _, terminated, truncated, _ = env.step(int(plan[i, t]))
                if terminated or truncated:
                    break
        return out
    envs = _BATCHED[task](num_envs=n_starts, config=config)
    envs.reset(seed=seed)
    alive = np.ones(n_starts, dtype=np.bool_)
    for t in range(n_steps + 1):
        for name, y in envs.features().items():
            out[alive, t, COLUMNS[name]] = y[alive]
        if t == n_steps:
            break
        _, _, terminated, truncated, _ = envs.step(plan[:, t])
        alive &= ~(terminated | truncated)
    return out


def explore(
    kind: str,
    task: str,
    n_envs: int,
    n_steps: int,
    *,
    seed: int,
    config: SimConfig | None = None,
) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]], NDArray[np.int64]]:
    """Record exploring learners for CVA: ``n_envs`` streams of ``n_steps`` rows each.

    Stream i plays the task's episodes one after another from the single env seeded
    seed + i (reset again at each episode's end), its learner taking held random actions
    (:class:`RandomHeld`, seeded seed + i). Row t pairs u(t) with the features y(t) seen
    before it, as :mod:`cvarl.sim.collect` records.

    Returns:
        ``(u, y, episode)``: u (n_envs * n_steps, 2), y object -> (rows, q) with NaN rows
        where not visible, and episode ids (no two streams share one).
    """
    _check(kind, task)
    config = config or SimConfig()
    plan = _explorer_plan(n_envs, n_steps, seed)
    objects = _SINGLE[task].task_objects
    y = {
        name: np.full((n_envs, n_steps, COLUMNS[name].stop - COLUMNS[name].start), np.nan)
        for name in objects
    }
    episode = np.zeros((n_envs, n_steps), dtype=np.int64)
    if kind == "pymunk":
        env = _SINGLE[task](config)
        for i in range(n_envs):
            env.reset(seed=seed + i)
            count = 0
            for t in range(n_steps):
                for name, value in env.features().items():
                    y[name][i, t] = value
                episode[i, t] = count
                _, _, terminated, truncated, _ = env.step(int(plan[i, t]))
                if terminated or truncated:
                    env.reset()
                    count += 1
    else:
        envs = _BATCHED[task](num_envs=n_envs, config=config)
        envs.reset(seed=seed)
        count = np.zeros(n_envs, dtype=np.int64)
        for t in range(n_steps):
            for name, value in envs.features().items():
                y[name][:, t] = value
            episode[:, t] = count
            _, _, terminated, truncated, _ = envs.step(plan[:, t])
            count += terminated | truncated
    u = np.asarray(ACTION_TABLE, dtype=np.float64)[plan.reshape(-1)]
    ids = (episode + np.arange(n_envs)[:, None] * (n_steps + 1)).reshape(-1)
    return u, {name: v.reshape(-1, v.shape[2]) for name, v in y.items()}, ids
