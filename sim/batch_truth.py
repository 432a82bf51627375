"""The true state of N envs as arrays, and the protocol of the batched controllers.

:class:`BatchTruth` is the scalar controllers' ``truth`` dict for k envs as rows
(:func:`world_truth` reads it from a :class:`~cvarl.sim.batch.BatchWorld`);
:class:`BatchBehavior` is what every batched controller of
:mod:`cvarl.sim.batch_behaviors` offers, and :class:`BatchController` their base.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.errors import ConfigError
from cvarl.sim.batch import BatchWorld

__all__ = ["BatchBehavior", "BatchController", "BatchTruth", "world_truth"]


class BatchTruth(NamedTuple):
    """The true state of k envs from one robot's view: the scalar ``truth``, as rows.

    Attributes:
        pose: The acting robot's (x_m, y_m, heading_rad), shape (k, 3).
        ball: (x_m, y_m, vx_mps, vy_mps), shape (k, 4).
        other: The other robot's pose, shape (k, 3); ``None``: there is none.
        goal: ``x_m``, ``y_left_m``, ``y_right_m``, ``height_m``, ``depth_m`` (every env's).
        touched: Whether the learner has touched the ball this episode, shape (k,);
            ``None``: not known (a truth without ``touched``: taken as touched).
    """

    pose: NDArray[np.float64]
    ball: NDArray[np.float64]
    other: NDArray[np.float64] | None
    goal: Mapping[str, float]
    touched: NDArray[np.bool_] | None = None


def world_truth(
    world: BatchWorld,
    robot: int = 0,
    other: int | None = None,
    *,
    index: NDArray[np.int64] | None = None,
    touched: NDArray[np.bool_] | None = None,
) -> BatchTruth:
    """Return the worlds' true states from robot ``robot``'s view, as :meth:`BatchWorld.truths`.

    Args:
        world: The batched world.
        robot: The robot whose view.
        other: The robot seen as "other"; default the lowest other index (``None`` with
            one robot).
        index: Only these worlds, in this order (default every world).
        touched: The worlds' ``touched`` flags, one per row; default none.
    """
    if other is None:
        other = next((i for i in range(world.n_robots) if i != robot), None)
    pose = world.pose if index is None else world.pose[index]
    return BatchTruth(
        pose=pose[:, robot],
        ball=world.ball if index is None else world.ball[index],
        other=None if other is None else pose[:, other],
        goal=world.goal_truth,
        touched=touched,
    )


class BatchBehavior(Protocol):
    """What every batched controller offers (see the module docstring).

    Attributes:
        n_envs: N, the envs it plays in.
        remembers: Whether its next action depends on the steps before (then it must
            see every step of every env, and be told the applied actions).
    """

    n_envs: int
    remembers: bool

    def reset(self, index: ArrayLike, seeds: ArrayLike) -> None:
        """Start the envs ``index``'s episodes; env ``index[j]`` is seeded ``seeds[j]``."""

    def act(self, truth: BatchTruth, index: ArrayLike | None = None) -> NDArray[np.int64]:
        """Return the envs ``index``'s actions (default every env's) on their rows of truth."""

    def executed(self, actions: ArrayLike, index: ArrayLike | None = None) -> None:
        """Learn the actions applied in the envs ``index`` after the last :meth:`act`."""


class BatchController:
    """Base of the batched controllers: N envs, memoryless unless told otherwise.

    Args:
        n_envs: N.

    Raises:
        ConfigError: If ``n_envs`` < 1.
    """

    remembers = False

    def __init__(self, n_envs: int) -> None:
        if n_envs < 1:
            raise ConfigError(f"n_envs: expected >= 1, got {n_envs}")
        self.n_envs = n_envs
        self._all = np.arange(n_envs, dtype=np.int64)

    def _rows(self, truth: BatchTruth | None, index: ArrayLike | None) -> NDArray[np.int64]:
        """Return the env indices asked for, checking that ``truth`` has a row for each."""
        rows = self._all if index is None else np.asarray(index, dtype=np.int64).reshape(-1)
        if truth is not None and len(truth.pose) != len(rows):
            raise ConfigError(
                f"{type(self).__name__}.act: expected a truth row per env asked "
                f"({len(rows)}), got {len(truth.pose)} rows"
            )
        return rows

    def reset(self, index: ArrayLike, seeds: ArrayLike) -> None:
        """Nothing to reset: the controller draws nothing and forgets nothing."""

    def executed(self, actions: ArrayLike, index: ArrayLike | None = None) -> None:
        """Ignore the applied actions: nothing here depends on them."""
