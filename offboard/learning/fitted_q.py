"""Fitted Q iteration over tile rows: every transition seen, backed up together.

Online Q-learning moves a cell a step alpha towards one target at a time, and the
reward of a success reaches the decisions before it one visit at a time.
Fitted Q iteration (Ernst, Geurts & Wehenkel 2005) keeps every transition
``(x, a, r, tau, x', terminal)`` the learner has seen and solves for Q on all of them at
once, repeating

    target_i = r_i + gamma^tau_i max_a' Q_k(x'_i, a')   (no bootstrap where terminal)
    Q_{k+1} = the regression of target on (x, a)

until Q stops changing. The regression here is the tile average: the weight of a tile
and action is the mean target of the transitions that chose the action in a state with
that tile active, divided by the number of tilings, so Q(x, a) = sum of x's weights is
the mean over tilings of the tile means (0 for a tile and action never seen). It is an
averager in Gordon's (1995) sense, each Q value a convex combination of targets (and
zeros), so the iteration is a contraction for gamma < 1 and converges; a tabular state
(one active row) makes it the certainty-equivalent value iteration of the empirical
model. The weights are :class:`~cvarl.offboard.learning.qlearning.SparseQ`'s (rows x
actions, Q summed over the active rows), so the pymunk learner plays them unchanged.

:class:`FittedTileQ` takes the place of
:class:`~cvarl.offboard.learning.learners.BatchTileQ` in
:class:`~cvarl.offboard.learning.batch_training.BatchTraining`: it chooses as that does
(epsilon-greedy on the current weights, ties at random, so an empty table explores
uniformly) and its :meth:`~FittedTileQ.update` keeps the transitions instead of
learning from them; :meth:`~FittedTileQ.fit` backs them all up. Between fits the data
are collected with the last fit's policy (a growing batch, Lange et al. 2012).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.shared.errors import ConfigError

__all__ = ["FittedTileQ"]


class FittedTileQ(BatchTileQ):
    """Tile-coded Q by fitted Q iteration on every transition kept (module docstring).

    Args:
        W: The weight table, refitted in place, shape (rows, actions).
        gamma: Discount per control step, below 1.
        rng: Generator for exploration and tie-breaking.
        sweeps: Most backups of every transition per :meth:`fit`.
        tolerance: A fit stops once no weight moves by more than this in a sweep.

    Raises:
        ConfigError: If gamma is not in [0, 1), ``sweeps`` is below 1 or W is not one
            C-contiguous block (it is refitted through a flat view).
    """

    def __init__(
        self,
        W: NDArray[np.float64],
        *,
        gamma: float,
        rng: np.random.Generator,
        sweeps: int = 100,
        tolerance: float = 1e-4,
    ) -> None:
        if not 0.0 <= gamma < 1.0 or sweeps < 1 or not W.flags.c_contiguous:
            raise ConfigError(
                f"FittedTileQ: expected gamma in [0, 1), sweeps >= 1 and a C-contiguous W, "
                f"got {gamma}, {sweeps} and contiguous={W.flags.c_contiguous}"
            )
        super().__init__(W, alpha=1.0, gamma=gamma, rng=rng)
        self.sweeps, self.tolerance = sweeps, tolerance
        self._kept: list[tuple[NDArray, ...]] = []
        #: Transitions kept so far.
        self.transitions = 0
        #: Sweeps the last fit took (``sweeps`` when it did not settle).
        self.last_sweeps = 0

    def update(
        self,
        x: NDArray[np.intp],
        a: NDArray[np.int64],
        r: NDArray[np.float64],
        tau: NDArray[np.int64],
        x_next: NDArray[np.intp],
        terminal: NDArray[np.bool_],
    ) -> NDArray[np.float64]:
        """Keep a batch of SMDP transitions for the next :meth:`fit`; W is not changed.

        The arguments are those of
        :meth:`BatchTileQ.update <cvarl.offboard.learning.learners.BatchTileQ.update>`.

        Returns:
            The TD errors on the current weights (what online Q-learning would step by).
        """
        k = np.arange(len(a))
        v_next = np.where(terminal, 0.0, self.values(x_next).max(axis=1))
        delta = r + self.gamma ** np.asarray(tau) * v_next - self.values(x)[k, a]
        self._kept.append(
            (
                np.array(x, dtype=np.intp),
                np.array(a, dtype=np.int64),
                np.array(r, dtype=np.float64),
                np.where(terminal, 0.0, self.gamma ** np.asarray(tau, dtype=np.float64)),
                np.array(x_next, dtype=np.intp),
            )
        )
        self.transitions += len(a)
        return delta

    def fit(self) -> float:
        """Refit W by fitted Q iteration on every transition kept; return the last change.

        Starts from the current W and sweeps until no weight moves by more than
        ``tolerance`` or ``sweeps`` are done (:attr:`last_sweeps` says which).

        Returns:
            The largest change of a weight in the last sweep (0 with nothing kept).
        """
        if not self._kept:
            self.last_sweeps = 0
            return 0.0
        x, a, r, discount, x_next = (np.concatenate(part) for part in zip(*self._kept, strict=True))
        self._kept = [(x, a, r, discount, x_next)]
        actions = self.W.shape[1]
        active = x.shape[1]
        seen, cell = np.unique((x * actions + a[:, None]).ravel(), return_inverse=True)
        scale = 1.0 / (np.bincount(cell) * active)
        weights = self.W.reshape(-1)  # a view: W is refitted in place
        warm = weights[seen]
        weights[:] = 0.0  # a cell never seen has no target
        weights[seen] = warm
        change = 0.0
        for sweep in range(1, self.sweeps + 1):
            self.last_sweeps = sweep
            target = r + discount * self.values(x_next).max(axis=1)
            fitted = np.bincount(cell, weights=np.repeat(target, active)) * scale
            change = float(np.abs(fitted - weights[seen]).max())
            weights[seen] = fitted
            if change <= self.tolerance:
                break
        return change
