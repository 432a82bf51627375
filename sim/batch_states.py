"""The robot's CVA state pipeline over N envs at once, and a batched greedy choice.

:class:`BatchStates` is the state pipeline of :class:`cvarl.shared.policy.StatePipeline`
for N envs: per object the past vector p(t) = [u(t-1..t-l); y(t-1..t-l)] (newest first)
kept as an (N, l (m + q)) array, the canonical states of every env as one matrix
product mu = (p - p_mean) U_n^T, quantized by the estimator's edges (``bisect_right``
as the robot's code), "not visible" B^n and "warming up" B^n + 1 as there, and the
objects combined in the same mixed radix. Given the same frames and actions it gives
each env the state index the robot's pipeline gives. :func:`greedy_rows` is the
robot's greedy choice (ties broken uniformly) for a batch of Q rows. The learners that
train on these states live in :mod:`cvarl.offboard.learning.learners`.

Example:
    states = BatchStates(estimators, n_envs=1024)
    s = states.state(envs.unwrapped.features())
    a = greedy_rows(q_table[s], rng)
    states.push(a, envs.unwrapped.features())   # (u(t), y(t)) once a(t) is chosen
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import Estimator
from cvarl.shared.errors import ConfigError

__all__ = ["BatchStates", "greedy_rows"]

_U = np.asarray(ACTION_TABLE, dtype=np.float64)


def greedy_rows(q: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.int64]:
    """Return argmax_a q[i, a] per row, ties broken uniformly at random."""
    best = q == q.max(axis=1, keepdims=True)
    return np.argmax(best * rng.random(q.shape), axis=1)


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
