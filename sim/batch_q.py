"""A batched tabular learner: CVA state estimators and Q-learning over N envs at once.

Two pieces, each the batched form of one the project already has:

- :class:`BatchStates`: the state pipeline of :class:`cvarl.shared.policy.StatePipeline`
  for N envs: per object the past vector p(t) = [u(t-1..t-l); y(t-1..t-l)] (newest first)
  kept as an (N, l (m + q)) array, the canonical states of every env as one matrix
  product mu = (p - p_mean) U_n^T, quantized by the estimator's edges (``bisect_right``
  as the robot's code), "not visible" B^n and "warming up" B^n + 1 as there, and the
  objects combined in the same mixed radix. Given the same frames and actions it gives
  each env the state index the robot's pipeline gives.
- :class:`BatchQ`: one-step tabular Q-learning (the paper's eq. 8) over the batch:
  epsilon-greedy with ties broken uniformly, and the update
  Q(s, a) += alpha (r + gamma max_a' Q(s', a') [not terminal] - Q(s, a)) for every env
  at once. Every TD error of a batch is computed from the table before the batch's
  update (a synchronous update), and the k transitions of a batch that share one (s, a)
  move it as k updates in a row towards their mean target would: by
  (1 - (1 - alpha)^k) times their mean TD error. Summed, as ``np.add.at`` alone would,
  they step it by k alpha, and a thousand envs in one "warming up" state made the table
  diverge (seen); their plain mean (one alpha step per batch) learned far slower. Where
  no two transitions of a batch share (s, a) and none's s' is another's s, the update
  equals :class:`cvarl.offboard.learning.qlearning.SparseQ`'s tabular
  update applied one transition after another (``tests/sim/test_batch_q.py``).

Example:
    states = BatchStates(estimators, n_envs=1024)
    q = BatchQ(states.n_states, rng=np.random.default_rng(0))
    s = states.state(envs.unwrapped.features())
    a = q.act(s, epsilon=0.1)
    states.push(a, envs.unwrapped.features())   # (u(t), y(t)) once a(t) is chosen
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import Estimator
from cvarl.shared.errors import ConfigError

__all__ = ["BatchQ", "BatchStates", "epsilon_greedy", "greedy_rows", "move_cells"]

_U = np.asarray(ACTION_TABLE, dtype=np.float64)


def greedy_rows(q: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.int64]:
    """Return argmax_a q[i, a] per row, ties broken uniformly at random."""
    best = q == q.max(axis=1, keepdims=True)
    return np.argmax(best * rng.random(q.shape), axis=1)


def epsilon_greedy(
    greedy: NDArray[np.int64], epsilon: float, n_actions: int, rng: np.random.Generator
) -> NDArray[np.int64]:
    """Replace each of ``greedy``'s actions, with probability ``epsilon``, by a uniform one."""
    explore = rng.random(greedy.shape[0]) < epsilon
    greedy[explore] = rng.integers(0, n_actions, int(explore.sum()))
    return greedy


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
        The distinct cells moved and how far each moved.
    """
    unique, which, counts = np.unique(cells, return_inverse=True, return_counts=True)
    total = np.bincount(which, weights=changes)
    moved = total * ((1.0 - (1.0 - alpha) ** counts) / (alpha * counts))
    table.reshape(-1)[unique] += moved
    return unique, moved


class _ObjectHistory:
    """One object's past vectors and visibility windows over N envs."""

    def __init__(self, est: Estimator, n_envs: int) -> None:
        self.name, self.l, self.m, self.q, self.n = est.object, est.l, est.m, est.q, est.n
        self.U_n_T = np.ascontiguousarray(np.asarray(est.U_n, dtype=np.float64).T)
        self.p_mean = np.asarray(est.p_mean, dtype=np.float64)
        self.edges = np.asarray(est.edges, dtype=np.float64)
        self.bins = self.edges.shape[1] + 1
        self.not_visible = self.bins**self.n
        self.cardinality = self.not_visible + 2
        self.radix = self.bins ** np.arange(self.n)
        self.p = np.zeros((n_envs, self.l * (self.m + self.q)))
        self.visible = np.zeros((n_envs, self.l), dtype=np.bool_)
        self.count = np.zeros(n_envs, dtype=np.int64)

    def value(self, y_now: NDArray[np.float64]) -> NDArray[np.int64]:
        hidden = np.isnan(y_now).any(axis=1)
        ready = (self.count == self.l) & self.visible.all(axis=1)
        value = np.where(hidden, self.not_visible, self.not_visible + 1)
        use = ready & ~hidden
        if use.any():
            mu = (self.p[use] - self.p_mean) @ self.U_n_T
            index = np.zeros(mu.shape[0], dtype=np.int64)
            for i in range(self.n):
                index += np.searchsorted(self.edges[i], mu[:, i], side="right") * self.radix[i]
            value[use] = index
        return value

    def push(self, u: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        m, q, l = self.m, self.q, self.l
        p, lm = self.p, l * m
        p[:, m:lm] = p[:, : lm - m].copy()
        p[:, :m] = u
        p[:, lm + q :] = p[:, lm : lm + (l - 1) * q].copy()
        p[:, lm : lm + q] = y
        self.visible[:, 1:] = self.visible[:, :-1].copy()
        self.visible[:, 0] = ~np.isnan(y).any(axis=1)
        np.minimum(self.count + 1, l, out=self.count)


class BatchStates:
    """The joint discrete state of several objects for N envs (StatePipeline, batched).

    Args:
        estimators: One estimator per object, in state-layout order.
        n_envs: N.

    Raises:
        ConfigError: If ``estimators`` is empty or ``n_envs`` < 1.
    """

    def __init__(self, estimators: Sequence[Estimator], n_envs: int) -> None:
        if not estimators:
            raise ConfigError("BatchStates: expected at least one estimator")
        if n_envs < 1:
            raise ConfigError(f"n_envs: expected >= 1, got {n_envs}")
        self.objects = [_ObjectHistory(est, n_envs) for est in estimators]
        self.names = [o.name for o in self.objects]
        radix = [1]
        for o in self.objects[:-1]:
            radix.append(radix[-1] * o.cardinality)
        self._radix = radix
        self.n_states = radix[-1] * self.objects[-1].cardinality

    def reset(self, index: ArrayLike) -> None:
        """Forget the history of the envs ``index`` (their episodes start afresh)."""
        for o in self.objects:
            o.count[index] = 0
            o.visible[index] = False

    def _get(self, ys: Mapping[str, NDArray[np.float64]], name: str) -> NDArray[np.float64]:
        try:
            return ys[name]
        except KeyError:
            raise KeyError(
                f"features of object {name!r} missing: the layout is {self.names}, got {sorted(ys)}"
            ) from None

    def state(self, y_now: Mapping[str, NDArray[np.float64]]) -> NDArray[np.int64]:
        """Return every env's joint state index, shape (N,).

        Args:
            y_now: The current frames' features by object, each (N, q); NaN rows: not
                visible.
        """
        index = np.zeros(self.objects[0].count.shape[0], dtype=np.int64)
        for o, radix in zip(self.objects, self._radix, strict=True):
            index += o.value(self._get(y_now, o.name)) * radix
        return index

    def push(self, actions: ArrayLike, ys: Mapping[str, NDArray[np.float64]]) -> None:
        """Append (u(t), y(t)) of every env: its action index and its frame's features."""
        u = _U[np.asarray(actions, dtype=np.int64)]
        for o in self.objects:
            o.push(u, self._get(ys, o.name))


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
