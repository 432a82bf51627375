"""The batched learners: tabular and tile-coded Q over a batch of transitions at once.

- :class:`BatchQ`: one-step tabular Q-learning (the paper's eq. 8) over the states of
  :class:`~cvarl.sim.batch_states.BatchStates`: epsilon-greedy with ties broken
  uniformly, and Q(s, a) += alpha (r + gamma max_a' Q(s', a') [not terminal] - Q(s, a))
  for every env at once.
- :class:`BatchTileQ`: :class:`~cvarl.offboard.learning.qlearning.SparseQ`'s one-step
  (SMDP) Q-learning update and its large-margin imitation step, for a batch of
  transitions over tile rows.

Both follow one update contract: every change of a batch is computed from the table
before the batch (a synchronous update), and the k changes of a batch that fall on one
cell move it as k updates in a row towards their mean target would: by
(1 - (1 - alpha)^k) times their mean change (:func:`move_cells`). Summed, as
``np.add.at`` alone would, they step it by k alpha, and a thousand envs in one "warming
up" state made the table diverge (seen); their plain mean (one alpha step per batch)
learned far slower. Where no two transitions of a batch share a cell, each update equals
the single learner's applied one transition after another (``tests/offboard/test_learners.py``,
``tests/sim/test_batch_tiles.py``). :class:`~cvarl.offboard.learning.fitted_q.FittedTileQ`
is the fitted-Q form of :class:`BatchTileQ`.

Example:
    states = BatchStates(estimators, n_envs=1024)
    q = BatchQ(states.n_states, rng=np.random.default_rng(0))
    s = states.state(envs.features())
    a = q.act(s, epsilon=0.1)
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.sim.batch_states import greedy_rows
from cvarl.sim.batch_tiles import tile_values

__all__ = ["BatchQ", "BatchTileQ", "epsilon_greedy", "move_cells"]


def epsilon_greedy(
    greedy: NDArray[np.int64], epsilon: float, n_actions: int, rng: np.random.Generator
) -> NDArray[np.int64]:
    """Replace each of ``greedy``'s actions, with probability ``epsilon``, by a uniform one."""
    explore = rng.random(greedy.shape[0]) < epsilon
    greedy[explore] = rng.integers(0, n_actions, int(explore.sum()))
    return greedy


@njit(cache=True)
def _group_cells(
    cells: NDArray[np.int64], order: NDArray[np.intp], changes: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    """Return the distinct cells (ascending), their changes' sums and counts.

    ``order`` sorts ``cells``. Each sum adds its changes in their order in ``cells``, from
    0.0, as ``np.bincount`` does.
    """
    unique = np.empty(len(cells), dtype=np.int64)
    group = np.empty(len(cells), dtype=np.int64)
    counts = np.zeros(len(cells), dtype=np.int64)
    g = -1
    for i in order:
        if g < 0 or cells[i] != unique[g]:
            g += 1
            unique[g] = cells[i]
        group[i] = g
        counts[g] += 1
    total = np.zeros(g + 1)
    for i in range(len(cells)):
        total[group[i]] += changes[i]
    return unique[: g + 1], total, counts[: g + 1]


@njit(cache=True)
def _td_errors(
    W: NDArray[np.float64],
    x: NDArray[np.intp],
    a: NDArray[np.int64],
    r: NDArray[np.float64],
    discount: NDArray[np.float64],
    x_next: NDArray[np.intp],
    terminal: NDArray[np.bool_],
    action_gap: float,
) -> NDArray[np.float64]:
    """The TD errors of :meth:`BatchTileQ.update`, every transition from the same W.

    target = r + discount max Q(x') (0 where terminal), less ``action_gap`` times the
    action gap (persistent advantage learning); the error is target - Q(x, a).
    """
    q, q_next = tile_values(W, x), tile_values(W, x_next)
    delta = np.empty(len(a))
    for i in range(len(a)):
        q_a = q[i, a[i]]
        v_next = 0.0 if terminal[i] else q_next[i].max()
        target = r[i] + discount[i] * v_next
        if action_gap != 0.0:
            gap = q[i].max() - q_a
            if not terminal[i]:
                # np.minimum: the first unless the second is smaller (or the first NaN).
                other = v_next - q_next[i, a[i]]
                gap = gap if gap < other or np.isnan(gap) else other
            target -= action_gap * gap
        delta[i] = target - q_a
    return delta


def move_cells(
    table: NDArray[np.float64], cells: NDArray[np.int64], changes: NDArray[np.float64], alpha: float
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Add a batch's changes to a table's flat cells; k changes on one cell move it less.

    The k changes falling on one cell move it by their mean times (1 - (1 - alpha)^k) /
    alpha: as k steps of size alpha in a row towards their mean target would, not k times
    as far (summed, a thousand envs in one state stepped it by 1000 alpha and the table
    diverged). One change on a cell is added as it is.

    Args:
        table: The table, changed in place (any shape; ``cells`` index it flat).
        cells: Each change's flat cell index.
        changes: Each change (a step of size alpha).
        alpha: The step size the changes were taken with.

    Returns:
        The distinct cells moved (ascending) and how far each moved.
    """
    cells = np.asarray(cells, dtype=np.int64)
    unique, total, counts = _group_cells(
        cells, np.argsort(cells), np.asarray(changes, dtype=np.float64)
    )
    if not len(counts):
        return unique, total
    # The share of each count k, found once per k (the same numbers per cell, fewer powers).
    k = np.arange(1, counts.max() + 1)
    moved = total * ((1.0 - (1.0 - alpha) ** k) / (alpha * k))[counts - 1]
    table.reshape(-1)[unique] += moved
    return unique, moved


class BatchQ:
    """A tabular Q-function over ``n_states`` x 7 actions learned for N envs at once.

    Args:
        n_states: Number of discrete states.
        alpha: Step size in (0, 1].
        gamma: Discount per step in [0, 1].
        initial_q: Initial value of every Q(s, a).
        rng: Generator for exploration and tie-breaking.

    Raises:
        ConfigError: If a setting is out of range.
    """

    def __init__(
        self,
        n_states: int,
        *,
        alpha: float = 0.5,
        gamma: float = 0.99,
        initial_q: float = 0.0,
        rng: np.random.Generator,
    ) -> None:
        if n_states < 1:
            raise ConfigError(f"n_states: expected >= 1, got {n_states}")
        if not 0.0 < alpha <= 1.0:
            raise ConfigError(f"alpha: expected in (0, 1], got {alpha}")
        if not 0.0 <= gamma <= 1.0:
            raise ConfigError(f"gamma: expected in [0, 1], got {gamma}")
        self.alpha, self.gamma, self.rng = alpha, gamma, rng
        self.Q = np.full((n_states, len(ACTION_TABLE)), float(initial_q))

    def greedy(self, states: NDArray[np.int64]) -> NDArray[np.int64]:
        """Return argmax_a Q(s, a) per env, ties broken uniformly at random."""
        return greedy_rows(self.Q[states], self.rng)

    def act(self, states: NDArray[np.int64], epsilon: float) -> NDArray[np.int64]:
        """Return epsilon-greedy actions per env: uniform with probability ``epsilon``."""
        return epsilon_greedy(self.greedy(states), epsilon, self.Q.shape[1], self.rng)

    def update(
        self,
        states: NDArray[np.int64],
        actions: NDArray[np.int64],
        rewards: NDArray[np.float64],
        next_states: NDArray[np.int64],
        terminal: NDArray[np.bool_],
    ) -> NDArray[np.float64]:
        """Apply the batch's Q-learning updates, from the table before it; the TD errors.

        The k transitions sharing one (s, a) move it by (1 - (1 - alpha)^k) times their
        mean TD error, as k updates in a row towards their mean target would.

        Args:
            states: s per env, shape (N,).
            actions: a per env.
            rewards: r per env.
            next_states: s' per env (ignored where terminal).
            terminal: The episode ended in s' (no bootstrap); a truncated episode is not
                terminal.
        """
        v_next = np.where(terminal, 0.0, self.Q[next_states].max(axis=1))
        delta = rewards + self.gamma * v_next - self.Q[states, actions]
        cells = np.asarray(states) * self.Q.shape[1] + np.asarray(actions)
        move_cells(self.Q, cells, self.alpha * delta, self.alpha)
        return delta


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
        return tile_values(self.W, x)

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
        delta = _td_errors(
            self.W,
            x,
            np.asarray(a, dtype=np.int64),
            np.asarray(r, dtype=np.float64),
            self.gamma ** np.asarray(tau),
            x_next,
            np.asarray(terminal, dtype=np.bool_),
            float(self.action_gap),
        )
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

        Through :func:`move_cells`: k changes on one cell move it as k
        steps in a row would.
        """
        n_actions = self.W.shape[1]
        cells = (x * n_actions + a[:, None]).ravel()
        unique, moved = move_cells(self.W, cells, np.repeat(change, x.shape[1]), self.alpha)
        if self.on_move is not None:
            self.on_move(unique // n_actions, unique % n_actions, moved)
