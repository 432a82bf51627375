"""Train a tabular policy in the batched world and score its greedy policy in either world.

:func:`learn` runs :class:`~cvarl.sim.batch_q.BatchQ` over the robot's CVA states
(:class:`~cvarl.sim.batch_q.BatchStates`) in a batched env, epsilon-greedy, with Learning
from Easy Missions (:class:`EasyMissions`: the start difficulty rises by a step each time
the success rate of a window of episodes passes a threshold). :func:`greedy_success`
plays the greedy policy of a Q-table from the same starts in the batched world (the batch
pipeline) or in the pymunk world (the robot's :class:`~cvarl.shared.policy.StatePipeline`,
step by step), both breaking ties at random as the robot's ``Policy.act`` does
(:meth:`BatchQ.greedy <cvarl.sim.batch_q.BatchQ.greedy>`).

Example:
    envs.reset(seed=0)
    q, stats = learn(envs, BatchStates(ests, n), BatchQ(n_states, rng=rng), 5000, epsilon=0.1)
    batched = greedy_success("batched", "shoot", ests, q.Q, 1000, seed=0)
    pymunk = greedy_success("pymunk", "shoot", ests, q.Q, 1000, seed=0)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.actions import action_vector
from cvarl.shared.bundle import Estimator
from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import StatePipeline
from cvarl.sim.batch_check import SUCCESS
from cvarl.sim.batch_env import EVENTS, BatchPassEnv, BatchShootEnv, BatchSoccerEnv
from cvarl.sim.batch_q import BatchQ, BatchStates
from cvarl.sim.config import SimConfig
from cvarl.sim.envs import PassEnv, ShootEnv

__all__ = ["EasyMissions", "LearnStats", "greedy_success", "learn"]


@dataclass(kw_only=True)
class EasyMissions:
    """Learning from Easy Missions: raise the difficulty as training succeeds.

    Attributes:
        threshold: Success rate of a window that moves the difficulty up.
        step: Difficulty added each time.
        window: Episodes per window.
        difficulty: The current difficulty (starts at 0).
    """

    threshold: float = 0.5
    step: float = 0.1
    window: int = 2000
    difficulty: float = 0.0
    _results: list[bool] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold <= 1.0 or not 0.0 < self.step <= 1.0 or self.window < 1:
            raise ConfigError(
                f"EasyMissions: expected threshold and step in (0, 1] and window >= 1, got "
                f"{self.threshold}, {self.step}, {self.window}"
            )

    def record(self, successes: Sequence[bool]) -> bool:
        """Record ended episodes; return whether the difficulty just moved up."""
        self._results.extend(successes)
        if len(self._results) < self.window:
            return False
        rate = float(np.mean(self._results))
        self._results.clear()
        if rate > self.threshold and self.difficulty < 1.0:
            self.difficulty = min(1.0, self.difficulty + self.step)
            return True
        return False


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
    missions: EasyMissions | None = None,
) -> tuple[BatchQ, LearnStats]:
    """Run epsilon-greedy one-step Q-learning for ``vector_steps`` steps of every env.

    Args:
        envs: The batched env, reset (at ``missions.difficulty`` with a curriculum).
        states: Its learner's state pipeline (one env per row), fresh.
        q: The Q-table learned in place.
        vector_steps: Steps of the whole batch.
        epsilon: Exploration rate.
        missions: Optional curriculum; without one the envs keep their difficulty.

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
            if missions is not None and missions.record(ended.tolist()):
                envs.set_difficulty(missions.difficulty)
        s = s_next
    stats.difficulty = float(envs.difficulty.mean())
    return q, stats


def _task(envs: BatchSoccerEnv) -> str:
    return "pass" if isinstance(envs, BatchPassEnv) else "shoot"


def greedy_success(
    kind: str,
    task: str,
    estimators: Sequence[Estimator],
    q_table: NDArray[np.float64],
    n_starts: int,
    *,
    seed: int,
    difficulty: float = 1.0,
    config: SimConfig | None = None,
) -> float:
    """Return the greedy policy's success rate, one episode from each start.

    Args:
        kind: ``"batched"`` or ``"pymunk"``.
        task: ``"shoot"`` or ``"pass"``.
        estimators: The policy's state estimators.
        q_table: Q over the pipeline's states, shape (n_states, 7).
        n_starts: Starts (start i: the single env's ``reset(seed=seed + i)``).
        seed: First start's seed; also seeds the tie-breaking.
        difficulty: Start difficulty.
        config: Simulator settings.

    Raises:
        ConfigError: If ``kind`` or ``task`` is unknown.
    """
    if kind not in ("batched", "pymunk") or task not in SUCCESS:
        raise ConfigError(
            f"greedy_success: expected kind batched/pymunk and task shoot/pass, got "
            f"{kind!r}, {task!r}"
        )
    config = config or SimConfig()
    policy = BatchQ(q_table.shape[0], rng=np.random.default_rng(seed))
    policy.Q = q_table
    if kind == "pymunk":
        env = (ShootEnv if task == "shoot" else PassEnv)(config)
        pipeline = StatePipeline(estimators)
        wins = 0
        for i in range(n_starts):
            env.reset(seed=seed + i, options={"difficulty": difficulty})
            pipeline.reset()
            while True:
                ys = env.features()
                action = int(policy.greedy(np.array([pipeline.state(ys)]))[0])
                pipeline.push(action_vector(action), ys)
                _, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    wins += info["event"] == SUCCESS[task]
                    break
        return wins / n_starts
    envs = (BatchShootEnv if task == "shoot" else BatchPassEnv)(num_envs=n_starts, config=config)
    envs.reset(seed=seed, options={"difficulty": difficulty})
    states = BatchStates(estimators, n_starts)
    codes = np.zeros(n_starts, dtype=np.int64)
    active = np.ones(n_starts, dtype=np.bool_)
    while active.any():
        ys = envs.features()
        a = policy.greedy(states.state(ys))
        states.push(a, ys)
        _, _, terminated, truncated, infos = envs.step(a)
        ended = active & (terminated | truncated)
        codes[ended] = infos["event"][ended]
        active &= ~ended
    return float(np.mean(codes == EVENTS.index(SUCCESS[task])))
