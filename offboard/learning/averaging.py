"""Polyak averaging of a Q-learner's weights without a pass over the table per episode.

The average moves towards the weights after every episode (Polyak & Juditsky 1992):
``avg <- avg + rate (W - avg)``. Written densely that rewrites the whole table each
episode (a 2^20 x 7 float64 table is 58 MB), though an episode touches a few thousand
rows. With the deviation ``D = avg - W`` the step is ``D <- (1 - rate) (D - dW)``, ``dW``
the episode's change of W: zero on every untouched row, where D only shrinks by a common
factor. So D is kept as ``scale * E``: the factor is one number, and each change of W is
subtracted from E (divided by the scale) where it happens, on its rows only.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["PolyakAverage"]

#: Below this scale E is folded back into D (E grows as 1 / scale).
_RESCALE_BELOW = 1e-150


class PolyakAverage:
    """The exponential average of a weight table, kept exactly at the cost of its updates.

    Args:
        weights: The learner's table (read, never written); the average starts equal to it.
        rate: The step towards the weights per episode, in (0, 1].

    Raises:
        ValueError: If ``rate`` is outside (0, 1].
    """

    def __init__(self, weights: NDArray[np.float64], rate: float) -> None:
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"PolyakAverage: rate expected in (0, 1], got {rate}")
        self._weights = weights
        self.rate = rate
        self._scale = 1.0
        self._deviation = np.zeros_like(weights)

    def moved(
        self, rows: NDArray[np.intp], action: int, change: NDArray[np.float64] | float
    ) -> None:
        """Record that ``weights[rows, action]`` just grew by ``change`` (as ``+=`` did)."""
        self._deviation[rows, action] -= change / self._scale

    def moved_cells(
        self, rows: NDArray[np.intp], actions: NDArray[np.int64], change: NDArray[np.float64]
    ) -> None:
        """Record that ``weights[rows[i], actions[i]]`` grew by ``change[i]``, distinct cells.

        Args:
            rows: Each cell's row, shape (k,).
            actions: Each cell's action, shape (k,).
            change: Each cell's change, shape (k,).
        """
        self._deviation[rows, actions] -= change / self._scale

    def end_episode(self, episodes: int = 1) -> None:
        """Move the average towards the weights: ``episodes`` episodes' steps."""
        self._scale *= (1.0 - self.rate) ** episodes
        if self._scale < _RESCALE_BELOW:
            self._deviation *= self._scale
            self._scale = 1.0

    def weights(self) -> NDArray[np.float64]:
        """Return the average (a new array)."""
        return self._weights + self._scale * self._deviation
