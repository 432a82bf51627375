"""Canonical states and visibility codes of N envs at once: CanonicalState, batched.

:class:`BatchCanonicalState` computes, for every env of a batch, what
:class:`~cvarl.shared.canonical_state.CanonicalState` computes for one robot with
``current_frame`` on (the state a ``tiles`` bundle acts on): each object's leading
canonical states mu(t+1) with the current frame in, U_n (p - p_mean) as one matrix
product over the envs whose state is ready, the visibility code (visible, warming up, or
where in the image it was last seen), and the key (the 3-bin quantization of z followed
by the codes, the hold's discrete state). ``tests/sim/test_batch_tiles.py`` checks it
against the single-robot class frame by frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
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
        seen = ~np.isnan(y_now).any(axis=1)
        third = np.floor(y_now[:, 0] / self._third_px)
        side = np.where(third <= 0, LOST_LEFT, np.where(third >= 2, LOST_RIGHT, LOST_CENTRE))
        self.last_side[rows[seen]] = side[seen]
        codes = np.where(seen, VISIBLE, self.last_side[rows])
        ready = seen & (self.count[rows] >= self.l - 1) & self.visible[rows].all(axis=1)
        codes[seen & ~ready] = WARMING_UP
        m, q, l = self.m, self.q, self.l
        k = int(ready.sum())
        p = np.empty((k, l * (m + q)))
        p[:, :m] = self.p_mean[:m]
        which = rows[ready]
        p[:, m : l * m] = self.u[which].reshape(k, (l - 1) * m)
        p[:, l * m : l * m + q] = y_now[ready]
        p[:, l * m + q :] = self.y[which].reshape(k, (l - 1) * q)
        return codes, ready, (p - self.p_mean) @ self.U_T

    def push(self, u: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        if self.l > 1:
            self.u[:, 1:] = self.u[:, :-1].copy()
            self.y[:, 1:] = self.y[:, :-1].copy()
            self.visible[:, 1:] = self.visible[:, :-1].copy()
            self.u[:, 0] = u
            self.y[:, 0] = y
            self.visible[:, 0] = ~np.isnan(y).any(axis=1)
        np.minimum(self.count + 1, self.l - 1, out=self.count)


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
            code, ready, mu = o.observe(ys[o.name][rows], rows)
            self.z[rows[ready], self._starts[i] : self._starts[i + 1]] = mu
            codes[:, i] = code
        z = self.z[rows]
        key = np.zeros(len(rows), dtype=np.int64)
        for column in z.T:
            key = 3 * key + (column >= -1.0).astype(np.int64) + (column >= 1.0)
        for column in codes.T:
            key = key * 8 + column
        return z, codes, key

    def push(self, actions: ArrayLike, ys: Mapping[str, NDArray[np.float64]]) -> None:
        """Append (u(t), y(t)) of every env: its action index and its frame's features."""
        u = _U[np.asarray(actions, dtype=np.int64)]
        for o in self.objects:
            o.push(u, ys[o.name])
