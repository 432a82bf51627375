"""Tile-coded Q over N envs at once: the learner's updates, the hold rule and a bundle's policy.

- :class:`BatchTileQ`: :class:`~cvarl.offboard.learning.qlearning.SparseQ`'s one-step
  (SMDP) Q-learning update and its large-margin imitation step, for a batch of
  transitions at once. Every change of a batch is computed from the table before it: for
  one transition, or transitions whose rows differ, exactly the single learner's updates
  one after another (``tests/sim/test_batch_tiles.py``); k changes on one cell move it as
  k steps in a row towards their mean would (:meth:`BatchTileQ._add`).
- :class:`BatchHold`: the hold rule of :class:`~cvarl.shared.policy.HeldGreedy` per env
  (an action lasts while the key does, at most ``cap_steps``).
- :class:`BatchTilePolicy`: a ``tiles`` bundle's greedy policy for N robots, as
  :class:`~cvarl.shared.policies.TilePolicy` runs it on one (ties broken uniformly at
  random, by this module's draw).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.bundle import ModelBundle
from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import HoldConfig
from cvarl.shared.tiles import TileCoder
from cvarl.sim.batch_canonical import BatchCanonicalState
from cvarl.sim.batch_q import epsilon_greedy, greedy_rows, move_cells

__all__ = ["BatchHold", "BatchTilePolicy", "BatchTileQ"]


class BatchTileQ:
    """A linear Q over tile rows, W (rows x actions), learned from batches of transitions.

    Args:
        W: The weight table, learned in place, shape (rows, actions).
        alpha: Step size, shared among a state's active rows.
        gamma: Discount per control step.
        imitation_margin: m of the large-margin loss on a teacher's labels.
        action_gap: k of persistent advantage learning (``LearnerConfig.action_gap``).
        rng: Generator for exploration and tie-breaking.

    Raises:
        ConfigError: If a setting is out of range.
    """

    def __init__(
        self,
        W: NDArray[np.float64],
        *,
        alpha: float,
        gamma: float,
        imitation_margin: float = 0.0,
        action_gap: float = 0.0,
        rng: np.random.Generator,
    ) -> None:
        if (
            not 0.0 < alpha <= 1.0
            or not 0.0 <= gamma <= 1.0
            or imitation_margin < 0
            or not 0.0 <= action_gap < 1.0
        ):
            raise ConfigError(
                f"BatchTileQ: expected alpha in (0, 1], gamma in [0, 1], margin >= 0, action "
                f"gap in [0, 1), got {alpha}, {gamma}, {imitation_margin}, {action_gap}"
            )
        self.W = W
        self.alpha, self.gamma, self.margin, self.rng = alpha, gamma, imitation_margin, rng
        self.action_gap = action_gap
        #: Told of every batch of changes of W as distinct cells (rows, actions, change),
        #: e.g. a PolyakAverage.
        self.on_move: Callable[[NDArray[np.intp], NDArray[np.int64], NDArray], None] | None = None

    def values(self, x: NDArray[np.intp]) -> NDArray[np.float64]:
        """Return Q(x_i, .) of every state, shape (k, actions), from rows x (k, active)."""
        return self.W[x].sum(axis=1)

    def choose(self, x: NDArray[np.intp], epsilon: float) -> NDArray[np.int64]:
        """Return epsilon-greedy actions: uniform with probability ``epsilon``."""
        greedy = greedy_rows(self.values(x), self.rng)
        return epsilon_greedy(greedy, epsilon, self.W.shape[1], self.rng)

    def update(
        self,
        x: NDArray[np.intp],
        a: NDArray[np.int64],
        r: NDArray[np.float64],
        tau: NDArray[np.int64],
        x_next: NDArray[np.intp],
        terminal: NDArray[np.bool_],
    ) -> NDArray[np.float64]:
        """Apply the batch's SMDP Q-learning updates; return the TD errors.

        Args:
            x: Rows where each action was chosen, shape (k, active).
            a: The actions, shape (k,).
            r: Rewards accumulated while held, discounted within the hold.
            tau: Control steps each was held (>= 1).
            x_next: Rows at the next decision (not read where ``terminal``).
            terminal: The episode ended in a terminal state (no bootstrap).
        """
        k = np.arange(len(a))
        q, q_next = self.values(x), self.values(x_next)
        v_next = np.where(terminal, 0.0, q_next.max(axis=1))
        target = r + self.gamma ** np.asarray(tau) * v_next
        if self.action_gap:
            gap = q.max(axis=1) - q[k, a]
            gap = np.where(terminal, gap, np.minimum(gap, v_next - q_next[k, a]))
            target -= self.action_gap * gap
        delta = target - q[k, a]
        self._add(x, a, self.alpha / x.shape[1] * delta)
        return delta

    def imitate(self, x: NDArray[np.intp], labels: NDArray[np.int64]) -> NDArray[np.float64]:
        """Take one step on the large-margin loss of each label; return the violations.

        Each is :meth:`SparseQ.imitate <cvarl.offboard.learning.qlearning.SparseQ.imitate>`:
        the label's value up and its strongest rival's down by alpha / 2 times the
        violation of the margin, nothing where the label already leads by it.
        """
        q = self.values(x)
        k = np.arange(len(labels))
        rivals = q + self.margin
        rivals[k, labels] = -np.inf
        rival = rivals.argmax(axis=1)
        violation = np.maximum(rivals[k, rival] - q[k, labels], 0.0)
        step = self.alpha * violation / (2 * x.shape[1])
        self._add(x, labels, step)
        self._add(x, rival, -step)
        return violation

    def _add(self, x: NDArray[np.intp], a: NDArray[np.int64], change: NDArray[np.float64]) -> None:
        """Add each transition's change to its rows.

        Through :func:`~cvarl.sim.batch_q.move_cells`: k changes on one cell move it as k
        steps in a row would.
        """
        n_actions = self.W.shape[1]
        cells = (x * n_actions + a[:, None]).ravel()
        unique, moved = move_cells(self.W, cells, np.repeat(change, x.shape[1]), self.alpha)
        if self.on_move is not None:
            self.on_move(unique // n_actions, unique % n_actions, moved)


class BatchHold:
    """Per env, the action held and for how long (the rule of ``HeldGreedy``).

    Args:
        hold: The hold settings.
        n_envs: N.
    """

    def __init__(self, hold: HoldConfig, n_envs: int) -> None:
        self.hold = hold
        self.held = np.zeros(n_envs, dtype=np.int64)
        self.key = np.full(n_envs, -1, dtype=np.int64)
        self.action = np.zeros(n_envs, dtype=np.int64)

    def reset(self, index: NDArray[np.int64]) -> None:
        """The envs' next frame decides (their episode starts)."""
        self.held[index] = 0

    def deciding(self, key: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Return which envs choose an action at this frame of discrete states ``key``."""
        keeps = self.hold.enabled & (key == self.key) & (self.held < self.hold.cap_steps)
        return (self.held == 0) | ~keeps

    def decide(self, index: NDArray[np.int64], actions: NDArray[np.int64], key: NDArray) -> None:
        """Record the actions chosen by the envs ``index`` in their states ``key``."""
        self.action[index] = actions
        self.key[index] = key
        self.held[index] = 0

    def step(self) -> NDArray[np.int64]:
        """Return every env's action for this frame and count it held one more step."""
        self.held += 1
        return self.action.copy()


class BatchTilePolicy:
    """A ``tiles`` bundle's greedy policy on N robots' features (``TilePolicy``, batched).

    Args:
        bundle: A verified ``tiles`` bundle.
        n_envs: N.
        rng: Generator for tie-breaking.

    Raises:
        ConfigError: If the bundle is not of kind ``tiles``.
    """

    def __init__(self, bundle: ModelBundle, n_envs: int, rng: np.random.Generator) -> None:
        if bundle.policy != "tiles" or bundle.tiles is None:
            raise ConfigError(f"BatchTilePolicy: runs tiles bundles, got kind {bundle.policy!r}")
        self.objects = tuple(est.object for est in bundle.objects)
        self.state = BatchCanonicalState(
            bundle.objects, bundle.tiles.dims, width_px=bundle.width_px, n_envs=n_envs
        )
        self.coder = TileCoder(bundle.tiles)
        self.weights = np.asarray(bundle.q_table, dtype=np.float64)
        self.hold = BatchHold(HoldConfig(cap_steps=bundle.hold_cap_steps), n_envs)
        self.rng = rng

    def reset(self, index: NDArray[np.int64]) -> None:
        """Forget the envs' histories (their episodes start)."""
        self.state.reset(index)
        self.hold.reset(index)

    def act(self, ys: Mapping[str, NDArray[np.float64]]) -> NDArray[np.int64]:
        """Return every env's action on this frame and push (action, frame) at once."""
        z, codes, key = self.state.observe(ys)
        deciding = self.hold.deciding(key)
        index = np.flatnonzero(deciding)
        if len(index):
            x = self.coder.active_many(z[index], codes[index])
            greedy = greedy_rows(self.weights[x].sum(axis=1), self.rng)
            self.hold.decide(index, greedy, key[index])
        actions = self.hold.step()
        self.state.push(actions, ys)
        return actions
