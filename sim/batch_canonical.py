"""Canonical states and visibility codes of N envs at once: CanonicalState, batched.

:class:`BatchCanonicalState` computes, for every env of a batch, what
:class:`~cvarl.shared.canonical_state.CanonicalState` computes for one robot with
``current_frame`` on (the state a ``tiles`` bundle acts on): each object's leading
canonical states mu(t+1) with the current frame in, U_n (p - p_mean) as one matrix
product over the envs whose state is ready, the visibility code (visible, warming up, or
where in the image it was last seen), and the key (the 3-bin quantization of z followed
by the codes, the hold's discrete state). ``tests/sim/test_batch_tiles.py`` checks it
against the single-robot class frame by frame.

Per frame, each object's codes, readiness and past vectors are one compiled pass
(numba, :func:`_window_rows`), its canonical states one numpy matrix product, and the
keys of every env one more pass; pushing a frame is one pass per object.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import Estimator
from cvarl.shared.errors import ConfigError
from cvarl.shared.visibility import (
    LOST_CENTRE,
    LOST_LEFT,
    LOST_RIGHT,
    NEVER_SEEN,
    VISIBLE,
    WARMING_UP,
)

__all__ = ["BatchCanonicalState"]

_U = np.asarray(ACTION_TABLE, dtype=np.float64)


@njit(cache=True, inline="always")
def _any_nan(row: NDArray[np.float64]) -> bool:
    for v in row:  # noqa: SIM110 (a loop numba compiles; any() of a generator it does not)
        if np.isnan(v):
            return True
    return False


@njit(cache=True)
def _window_rows(
    y_now: NDArray[np.float64],
    rows: NDArray[np.int64],
    third_px: float,
    count: NDArray[np.int64],
    visible: NDArray[np.bool_],
    u: NDArray[np.float64],
    y: NDArray[np.float64],
    last_side: NDArray[np.int64],
    p_mean: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.float64]]:
    """One object's codes, readiness and ready past vectors of the envs ``rows``.

    ``y_now`` holds the rows' features; a seen row's side is written to ``last_side``.
    Returns the codes (k,), which are ready (k,) and the ready rows' p (ready, l (m + q)).
    """
    k, q = y_now.shape
    past, m = u.shape[1], u.shape[2]
    lm = (past + 1) * m
    codes = np.empty(k, dtype=np.int64)
    ready = np.zeros(k, dtype=np.bool_)
    for j in range(k):
        r = rows[j]
        if _any_nan(y_now[j]):
            codes[j] = last_side[r]
            continue
        third = np.floor(y_now[j, 0] / third_px)
        last_side[r] = LOST_LEFT if third <= 0 else (LOST_RIGHT if third >= 2 else LOST_CENTRE)
        ok = count[r] >= past
        for s in range(past):
            ok = ok and visible[r, s]
        ready[j] = ok
        codes[j] = VISIBLE if ok else WARMING_UP
    p = np.empty((int(ready.sum()), lm + (past + 1) * q))
    i = 0
    for j in range(k):
        if not ready[j]:
            continue
        r = rows[j]
        p[i, :m] = p_mean[:m]
        for s in range(past):
            p[i, (s + 1) * m : (s + 2) * m] = u[r, s]
            p[i, lm + (s + 1) * q : lm + (s + 2) * q] = y[r, s]
        p[i, lm : lm + q] = y_now[j]
        i += 1
    return codes, ready, p


@njit(cache=True)
def _push_window(
    u_hist: NDArray[np.float64],
    y_hist: NDArray[np.float64],
    visible: NDArray[np.bool_],
    count: NDArray[np.int64],
    u: NDArray[np.float64],
    y: NDArray[np.float64],
) -> None:
    """Shift every env's last l-1 pairs one back and put (u, y) first."""
    past = visible.shape[1]
    for i in range(count.shape[0]):
        if past > 0:
            for s in range(past - 1, 0, -1):
                u_hist[i, s] = u_hist[i, s - 1]
                y_hist[i, s] = y_hist[i, s - 1]
                visible[i, s] = visible[i, s - 1]
            u_hist[i, 0] = u[i]
            y_hist[i, 0] = y[i]
            visible[i, 0] = not _any_nan(y[i])
        count[i] = min(count[i] + 1, past)


@njit(cache=True)
def _keys(z: NDArray[np.float64], codes: NDArray[np.int64]) -> NDArray[np.int64]:
    """Per row, the 3-bin quantization of z (edges -1, 1) then the codes, as one integer."""
    key = np.zeros(z.shape[0], dtype=np.int64)
    for i in range(z.shape[0]):
        k = 0
        for c in range(z.shape[1]):
            k = 3 * k + (z[i, c] >= -1.0) + (z[i, c] >= 1.0)
        for c in range(codes.shape[1]):
            k = k * 8 + codes[i, c]
        key[i] = k
    return key


class _ObjectWindow:
    """One object's last l-1 pairs (u, y) over N envs, newest first, and its last side."""

    def __init__(self, est: Estimator, dim: int, n_envs: int, third_px: float) -> None:
        self.name, self.l, self.m, self.q = est.object, est.l, est.m, est.q
        self.dim = dim
        self.U_T = np.ascontiguousarray(np.asarray(est.U_n, dtype=np.float64)[:dim].T)
        self.p_mean = np.asarray(est.p_mean, dtype=np.float64)
        past = self.l - 1
        self.u = np.zeros((n_envs, past, self.m))
        self.y = np.zeros((n_envs, past, self.q))
        self.visible = np.zeros((n_envs, past), dtype=np.bool_)
        self.count = np.zeros(n_envs, dtype=np.int64)
        self.last_side = np.full(n_envs, NEVER_SEEN, dtype=np.int64)
        self._third_px = third_px

    def reset(self, index: ArrayLike) -> None:
        self.count[index] = 0
        self.visible[index] = False
        self.last_side[index] = NEVER_SEEN

    def observe(
        self, y_now: NDArray[np.float64], rows: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.float64]]:
        """Return the rows' codes, which are ready, and mu of the ready ones (k, dim)."""
        codes, ready, p = _window_rows(
            y_now,
            rows,
            self._third_px,
            self.count,
            self.visible,
            self.u,
            self.y,
            self.last_side,
            self.p_mean,
        )
        return codes, ready, (p - self.p_mean) @ self.U_T

    def push(self, u: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        _push_window(self.u, self.y, self.visible, self.count, u, y)


class BatchCanonicalState:
    """Per frame and env, each object's leading canonical states, codes and the key.

    Args:
        estimators: One per object, in state-layout order.
        dims: Leading canonical states per object (a ``tiles`` bundle's ``tiles.dims``).
        width_px: Image width (for the lost-side codes).
        n_envs: N.

    Raises:
        ConfigError: If ``estimators`` is empty, ``dims`` does not match it, or ``n_envs``
            is below 1.

    Attributes:
        z: Per env, the objects' canonical states (a lost object keeps its last values),
            shape (N, sum(dims)).
    """

    def __init__(
        self, estimators: Sequence[Estimator], dims: Sequence[int], *, width_px: int, n_envs: int
    ) -> None:
        if not estimators or len(dims) != len(estimators) or n_envs < 1:
            raise ConfigError(
                f"BatchCanonicalState: expected one dim per estimator and n_envs >= 1, got "
                f"{len(estimators)} estimators, dims {tuple(dims)}, n_envs {n_envs}"
            )
        dims = tuple(min(int(d), est.n) for d, est in zip(dims, estimators, strict=True))
        self.dims = dims
        self.names = tuple(est.object for est in estimators)
        self.objects = [
            _ObjectWindow(est, d, n_envs, width_px / 3.0)
            for est, d in zip(estimators, dims, strict=True)
        ]
        self.z = np.zeros((n_envs, sum(dims)))
        self._starts = np.concatenate([[0], np.cumsum(dims)]).astype(int)
        self._all = np.arange(n_envs)

    def reset(self, index: ArrayLike) -> None:
        """Forget the envs' histories and sides seen; their z back to zeros."""
        for o in self.objects:
            o.reset(index)
        self.z[index] = 0.0

    def observe(
        self, ys: Mapping[str, NDArray[np.float64]], index: NDArray[np.int64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
        """Update z from this frame; return z, the codes and the keys of the envs ``index``.

        Call it once per frame and env (it remembers where lost objects were seen).

        Args:
            ys: Per object, every env's features (N, q); NaN rows: not visible.
            index: The envs observed (default every env).

        Returns:
            z (k, sum(dims)), codes (k, objects) and keys (k,) of the envs observed.
        """
        rows = self._all if index is None else np.asarray(index, dtype=np.int64)
        codes = np.empty((len(rows), len(self.objects)), dtype=np.int64)
        for i, o in enumerate(self.objects):
            y_now = ys[o.name] if index is None else ys[o.name][rows]
            code, ready, mu = o.observe(y_now, rows)
            self.z[rows[ready], self._starts[i] : self._starts[i + 1]] = mu
            codes[:, i] = code
        z = self.z[rows]
        return z, codes, _keys(z, codes)

    def push(self, actions: ArrayLike, ys: Mapping[str, NDArray[np.float64]]) -> None:
        """Append (u(t), y(t)) of every env: its action index and its frame's features."""
        u = _U[np.asarray(actions, dtype=np.int64)]
        for o in self.objects:
            o.push(u, ys[o.name])
