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

Per frame, each object's readiness is one compiled pass (numba), its canonical states
one numpy matrix product, their quantization another pass; pushing a frame is one pass
per object, and the greedy choice one pass over the rows and their random draws.

Example:
    states = BatchStates(estimators, n_envs=1024)
    s = states.state(envs.unwrapped.features())
    a = greedy_rows(q_table[s], rng)
    states.push(a, envs.unwrapped.features())   # (u(t), y(t)) once a(t) is chosen
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import Estimator
from cvarl.shared.errors import ConfigError

__all__ = ["BatchStates", "greedy_rows"]

_U = np.asarray(ACTION_TABLE, dtype=np.float64)


def greedy_rows(q: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.int64]:
    """Return argmax_a q[i, a] per row, ties broken uniformly at random."""
    return _argmax_drawn(q, rng.random(q.shape))


@njit(cache=True)
def _argmax_drawn(q: NDArray[np.float64], draws: NDArray[np.float64]) -> NDArray[np.int64]:
    """Per row, the first a of the largest draws[i, a] among the a where q[i] is largest.

    A row's other actions count as 0.0 (``argmax((q == max) * draws)``); a NaN in a row
    makes its largest NaN, equal to none: action 0.
    """
    out = np.zeros(q.shape[0], dtype=np.int64)
    for i in range(q.shape[0]):
        top = q[i, 0]
        for a in range(1, q.shape[1]):
            if q[i, a] > top or np.isnan(q[i, a]):
                top = q[i, a]
        best = draws[i, 0] if q[i, 0] == top else 0.0
        for a in range(1, q.shape[1]):
            drawn = draws[i, a] if q[i, a] == top else 0.0
            if drawn > best:
                best, out[i] = drawn, a
    return out


@njit(cache=True)
def _ready_values(
    y_now: NDArray[np.float64],
    count: NDArray[np.int64],
    visible: NDArray[np.bool_],
    not_visible: int,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Per env, "not visible" or "warming up", and whether its state is ready instead."""
    n, q = y_now.shape
    value = np.empty(n, dtype=np.int64)
    use = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        hidden = False
        for c in range(q):
            if np.isnan(y_now[i, c]):
                hidden = True
        value[i] = not_visible if hidden else not_visible + 1
        ready = count[i] == visible.shape[1]
        for s in range(visible.shape[1]):
            ready = ready and visible[i, s]
        use[i] = ready and not hidden
    return value, use


@njit(cache=True)
def _quantize(
    mu: NDArray[np.float64],
    edges: NDArray[np.float64],
    radix: NDArray[np.int64],
    value: NDArray[np.int64],
    use: NDArray[np.bool_],
) -> None:
    """Write the ready envs' bin index (``bisect_right`` per state, mixed radix) to value."""
    j = 0
    for i in range(value.shape[0]):
        if use[i]:
            index = 0
            for d in range(mu.shape[1]):
                index += np.searchsorted(edges[d], mu[j, d], side="right") * radix[d]
            value[i] = index
            j += 1


@njit(cache=True)
def _push_past(
    p: NDArray[np.float64],
    visible: NDArray[np.bool_],
    count: NDArray[np.int64],
    u: NDArray[np.float64],
    y: NDArray[np.float64],
) -> None:
    """Shift every env's past vector one step back and put (u, y) newest."""
    l, m, q = visible.shape[1], u.shape[1], y.shape[1]
    lm = l * m
    for i in range(p.shape[0]):
        for c in range(lm - 1, m - 1, -1):
            p[i, c] = p[i, c - m]
        for c in range(lm + l * q - 1, lm + q - 1, -1):
            p[i, c] = p[i, c - q]
        seen = True
        for c in range(m):
            p[i, c] = u[i, c]
        for c in range(q):
            p[i, lm + c] = y[i, c]
            if np.isnan(y[i, c]):
                seen = False
        for s in range(l - 1, 0, -1):
            visible[i, s] = visible[i, s - 1]
        visible[i, 0] = seen
        count[i] = min(count[i] + 1, l)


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
        value, use = _ready_values(y_now, self.count, self.visible, self.not_visible)
        if use.any():
            mu = (self.p[use] - self.p_mean) @ self.U_n_T
            _quantize(mu, self.edges, self.radix, value, use)
        return value

    def push(self, u: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        _push_past(self.p, self.visible, self.count, u, y)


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
