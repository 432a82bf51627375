"""Train a tabular policy over the robot's CVA states in the batched world.

:func:`learn` runs :class:`~cvarl.offboard.learning.learners.BatchQ` over the robot's CVA
states (:class:`~cvarl.sim.batch_states.BatchStates`) in a batched env, epsilon-greedy,
with Learning from Easy Missions when given a
:class:`~cvarl.offboard.learning.episodes.Curriculum`. Its greedy policy is scored by
:mod:`cvarl.offboard.learning.scoring` (:class:`~cvarl.offboard.learning.scoring.TablePolicy`
in the batched world, :class:`~cvarl.offboard.learning.scoring.TablePlayer` in pymunk).

Example:
    envs.reset(seed=0)
    q, stats = learn(envs, BatchStates(ests, n), BatchQ(n_states, rng=rng), 5000, epsilon=0.1)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cvarl.offboard.learning.episodes import Curriculum
from cvarl.offboard.learning.learners import BatchQ
from cvarl.sim.batch_check import SUCCESS
from cvarl.sim.batch_env import EVENTS, BatchPassEnv, BatchSoccerEnv
from cvarl.sim.batch_states import BatchStates

__all__ = ["LearnStats", "learn"]


@dataclass
class LearnStats:
    """What a training run did: episodes, successes and the difficulty reached."""

    episodes: int = 0
    successes: int = 0
    difficulty: float = 1.0


def learn(
    envs: BatchSoccerEnv,
    states: BatchStates,
    q: BatchQ,
    vector_steps: int,
    *,
    epsilon: float,
    curriculum: Curriculum | None = None,
) -> tuple[BatchQ, LearnStats]:
    """Run epsilon-greedy one-step Q-learning for ``vector_steps`` steps of every env.

    Args:
        envs: The batched env, reset (at ``curriculum.difficulty`` with a curriculum).
        states: Its learner's state pipeline (one env per row), fresh.
        q: The Q-table learned in place.
        vector_steps: Steps of the whole batch.
        epsilon: Exploration rate.
        curriculum: Optional Learning from Easy Missions; without one the envs keep their
            difficulty.

    Returns:
        ``q`` and the run's statistics.
    """
    success = EVENTS.index(SUCCESS[_task(envs)])
    stats = LearnStats()
    ys = envs.features()
    s = states.state(ys)
    for _ in range(vector_steps):
        a = q.act(s, epsilon)
        states.push(a, ys)
        _, rewards, terminated, truncated, infos = envs.step(a)
        done = terminated | truncated
        s_next = states.state(envs.final_features())
        q.update(s, a, rewards, s_next, terminated)
        ys = envs.features()
        if done.any():
            ended = infos["event"][done] == success
            stats.episodes += int(done.sum())
            stats.successes += int(ended.sum())
            states.reset(np.flatnonzero(done))
            s_next = states.state(ys)
            if curriculum is not None and curriculum.record_many(ended):
                envs.set_difficulty(curriculum.difficulty)
        s = s_next
    stats.difficulty = float(envs.difficulty.mean())
    return q, stats


def _task(envs: BatchSoccerEnv) -> str:
    return "pass" if isinstance(envs, BatchPassEnv) else "shoot"
