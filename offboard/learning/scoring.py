"""Greedy scoring: a policy's success on given starts, one episode from each start.

Two worlds, one loop each:

- the **batched world** (:func:`greedy_success`): N starts in one vector env
  (:class:`~cvarl.sim.batch_env.BatchSoccerEnv` or
  :class:`~cvarl.sim.batch_fleet.BatchFleetEnv`), env i from the trial seed ``seed + i``,
  played by a :class:`BatchPolicy` (a ``tiles`` bundle as the robot runs it,
  :class:`~cvarl.sim.batch_tiles.BatchTilePolicy`; a Q-table over the CVA states,
  :class:`TablePolicy`; a weight table over a representation with the robot's hold rule,
  :class:`RepresentationPolicy`); only each env's first episode counts;
- the **pymunk world** (:func:`evaluate`): one env, start after start, played by a
  :class:`Player` (the robot's own policy code on a bundle, :class:`BundlePlayer`; the
  exploring policy, :class:`ExplorerPlayer`; a Q-table over the robot's state pipeline,
  :class:`TablePlayer`).

Every greedy choice breaks ties uniformly at random, as the robot's ``Policy.act`` does.

Example:
    policy = BatchTilePolicy(bundle, 200, np.random.default_rng(0))
    won = greedy_success(policy, make_env(200), seed=80_000_000, success="goal")
    rate = bundle_success(make_env, bundle, episodes=200, seed=80_000_000)
    rate = evaluate(BundlePlayer(bundle, 0), env, "shoot", episodes=200, seed_base=80_000_000)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.learning.batch_encoders import BatchRepresentation
from cvarl.offboard.learning.tasks import SUCCESS_EVENTS
from cvarl.shared.actions import ACTION_TABLE, action_vector
from cvarl.shared.bundle import Estimator, ModelBundle
from cvarl.shared.explore import Explorer
from cvarl.shared.policies import make_policy
from cvarl.shared.policy import HoldConfig, StatePipeline
from cvarl.sim.batch_env import EVENTS
from cvarl.sim.batch_states import BatchStates, greedy_rows
from cvarl.sim.batch_tiles import BatchHold, BatchTilePolicy, tile_values
from cvarl.sim.fleet_game import LEARNER_SUCCESS

__all__ = [
    "BatchPolicy",
    "BundlePlayer",
    "ExplorerPlayer",
    "Player",
    "RepresentationPolicy",
    "TablePlayer",
    "TablePolicy",
    "bundle_success",
    "evaluate",
    "evaluate_bundle",
    "greedy_success",
]

Frames = Mapping[str, NDArray[np.float64]]


class BatchPolicy(Protocol):
    """A policy over N envs: one action per env per frame."""

    def reset(self, index: NDArray[np.int64]) -> None:
        """Forget the envs' histories (their episodes start)."""

    def act(self, ys: Frames) -> NDArray[np.int64]:
        """Return every env's action on this frame, shape (N,), and remember the frame."""


def greedy_success(
    policy: BatchPolicy, envs: Any, *, seed: int, success: str, difficulty: float = 1.0
) -> NDArray[np.bool_]:
    """Return, per env, whether its first episode from trial ``seed + i`` succeeded.

    Args:
        policy: Plays every env (built for ``envs.num_envs`` envs).
        envs: A batched env, not yet reset.
        seed: The first env's trial seed.
        success: The success event's name (an :data:`~cvarl.sim.batch_env.EVENTS` name).
        difficulty: The starts' difficulty.
    """
    n = envs.num_envs
    envs.reset(seed=seed, options={"difficulty": difficulty})
    policy.reset(np.arange(n))
    codes = np.zeros(n, dtype=np.int64)
    running = np.ones(n, dtype=np.bool_)
    while running.any():
        _, _, terminated, truncated, infos = envs.step(policy.act(envs.features()))
        ended = terminated | truncated
        codes[running & ended] = infos["event"][running & ended]
        running &= ~ended
        policy.reset(np.flatnonzero(ended))
    return codes == EVENTS.index(success)


def bundle_success(
    make_env: Callable[[int], Any], bundle: ModelBundle, *, episodes: int, seed: int
) -> float:
    """Return a ``tiles`` bundle's greedy success on fleet trials ``seed .. seed + episodes - 1``.

    Args:
        make_env: Builds the batched fleet env of N envs (its partner included).
        bundle: The policy, run as the robot runs it (batched).
        episodes: Starts, one env each.
        seed: The first start's trial seed; also seeds the tie-breaking.
    """
    env = make_env(episodes)
    policy = BatchTilePolicy(bundle, episodes, np.random.default_rng(seed))
    won = greedy_success(policy, env, seed=seed, success=LEARNER_SUCCESS[env.role])
    return float(won.mean())


class TablePolicy:
    """A Q-table's greedy policy over the CVA states of N envs, deciding every frame.

    Args:
        estimators: The state pipeline's estimators.
        q_table: Q over the pipeline's states, shape (n_states, actions).
        n_envs: N.
        rng: Breaks ties.
    """

    def __init__(
        self,
        estimators: Sequence[Estimator],
        q_table: NDArray[np.float64],
        n_envs: int,
        rng: np.random.Generator,
    ) -> None:
        self.states = BatchStates(estimators, n_envs)
        self.q_table, self.rng = q_table, rng

    def reset(self, index: NDArray[np.int64]) -> None:
        """Forget the envs' histories."""
        self.states.reset(index)

    def act(self, ys: Frames) -> NDArray[np.int64]:
        """The greedy action of every env's state; the frame is pushed."""
        actions = greedy_rows(self.q_table[self.states.state(ys)], self.rng)
        self.states.push(actions, ys)
        return actions


class RepresentationPolicy:
    """A weight table's greedy policy over a representation's rows, under the hold rule.

    Args:
        rep: The representation, for N envs.
        weights: Q-weights, rows x actions; not changed.
        hold: The hold rule.
        n_envs: N.
        rng: Breaks ties.
    """

    def __init__(
        self,
        rep: BatchRepresentation,
        weights: NDArray[np.float64],
        hold: HoldConfig,
        n_envs: int,
        rng: np.random.Generator,
    ) -> None:
        self.rep, self.weights, self.rng = rep, weights, rng
        self.hold = BatchHold(hold, n_envs)

    def reset(self, index: NDArray[np.int64]) -> None:
        """Forget the envs' histories and holds."""
        self.rep.reset(index)
        self.hold.reset(index)

    def act(self, ys: Frames) -> NDArray[np.int64]:
        """Decide where the hold rule says so, greedily; the frame is pushed."""
        z, codes, key = self.rep.observe(ys)
        deciding = np.flatnonzero(self.hold.deciding(key))
        if len(deciding):
            x = self.rep.rows(z[deciding], codes[deciding], key[deciding])
            greedy = greedy_rows(tile_values(self.weights, x), self.rng)
            self.hold.decide(deciding, greedy, key[deciding])
        actions = self.hold.step()
        self.rep.push(actions, ys)
        return actions


class Player(Protocol):
    """What plays an episode in the pymunk world: the robot's policy, or its explorer."""

    def reset(self) -> None:
        """Start an episode."""

    def act(self, ys: Frames, t_s: float) -> int:
        """Return the action for this frame."""

    def push(self, action: int, ys: Frames) -> None:
        """Record the action applied on this frame."""


class BundlePlayer:
    """A bundle's greedy policy, run by the robot's own code (``make_policy``)."""

    def __init__(self, bundle: ModelBundle, seed: int) -> None:
        self.policy = make_policy(bundle, rng=np.random.default_rng(seed))

    def reset(self) -> None:
        """Forget the history."""
        self.policy.reset()

    def act(self, ys: Frames, t_s: float) -> int:
        """The greedy action of the frame's state."""
        return self.policy.act(ys)

    def push(self, action: int, ys: Frames) -> None:
        """Append (u, y) to the history."""
        self.policy.push(action, ys)


class ExplorerPlayer:
    """The robot's exploring policy: random actions held 0.2-1.5 s (the agent's default)."""

    def __init__(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._explorer = Explorer(self._rng, 0.2, 1.5, len(ACTION_TABLE))

    def reset(self) -> None:
        """A new hold starts with the episode."""
        self._explorer = Explorer(self._rng, 0.2, 1.5, len(ACTION_TABLE))

    def act(self, ys: Frames, t_s: float) -> int:
        """The held random action."""
        return self._explorer.act(t_s)

    def push(self, action: int, ys: Frames) -> None:
        """Nothing to remember."""


class TablePlayer:
    """A Q-table's greedy policy over the robot's state pipeline, deciding every frame.

    Args:
        estimators: The pipeline's estimators.
        q_table: Q over the pipeline's states, shape (n_states, actions).
        rng: Breaks ties.
    """

    def __init__(
        self,
        estimators: Sequence[Estimator],
        q_table: NDArray[np.float64],
        rng: np.random.Generator,
    ) -> None:
        self.pipeline = StatePipeline(estimators)
        self.q_table, self.rng = q_table, rng

    def reset(self) -> None:
        """Forget the history."""
        self.pipeline.reset()

    def act(self, ys: Frames, t_s: float) -> int:
        """The greedy action of the frame's state."""
        row = self.q_table[[self.pipeline.state(ys)]]
        return int(greedy_rows(row, self.rng)[0])

    def push(self, action: int, ys: Frames) -> None:
        """Append (u, y) to the history."""
        self.pipeline.push(action_vector(action), ys)


def evaluate(
    player: Player, env: Any, task: str, *, episodes: int, seed_base: int, difficulty: float = 1.0
) -> float:
    """Return a player's success rate on the starts ``seed_base .. seed_base + episodes - 1``.

    Args:
        player: The policy under test.
        env: The unwrapped pymunk env it plays in (e.g.
            :func:`~cvarl.offboard.learning.tasks.make_env`).
        task: ``shoot`` or ``pass`` (which event is success).
        episodes: Number of starts.
        seed_base: First start.
        difficulty: The starts' difficulty.
    """
    dt_s = 1.0 / env.config.physics.control_hz
    wins = 0
    for seed in range(seed_base, seed_base + episodes):
        env.reset(seed=seed, options={"difficulty": difficulty})
        player.reset()
        info: dict[str, Any] = {}
        step = 0
        while True:
            ys = env.features()
            action = player.act(ys, step * dt_s)
            _, _, terminated, truncated, info = env.step(action)
            player.push(action, ys)
            step += 1
            if terminated or truncated:
                break
        wins += info.get("event") == SUCCESS_EVENTS[task]
    return wins / episodes


def evaluate_bundle(
    bundle: ModelBundle, env: Any, task: str, *, episodes: int, seed_base: int
) -> float:
    """Return the success rate of a bundle's greedy policy (see :func:`evaluate`)."""
    player = BundlePlayer(bundle, seed_base)
    return evaluate(player, env, task, episodes=episodes, seed_base=seed_base)
