"""The exploring policy: random actions held for random durations (the paper's §4).

Both sides run it: the robot explores with it before it has a model, and the simulator
and the trainer play it as the exploring partner or baseline. It lives here so neither
``sim`` nor ``offboard`` imports ``onboard``.

Example:
    explorer = Explorer(np.random.default_rng(0), 0.5, 2.0, len(ACTION_TABLE))
    action = explorer.act(t_s)
"""

from __future__ import annotations

import numpy as np

from cvarl.shared.actions import STOP_ACTION

__all__ = ["Explorer"]


class Explorer:
    """Random actions held for random durations (the paper's data collection, §4).

    Args:
        rng: Random generator.
        hold_min_s: Shortest hold.
        hold_max_s: Longest hold.
        n_actions: Size of the action table.
    """

    def __init__(
        self, rng: np.random.Generator, hold_min_s: float, hold_max_s: float, n_actions: int
    ) -> None:
        self._rng = rng
        self._lo, self._hi = hold_min_s, hold_max_s
        self._n = n_actions
        self._action = STOP_ACTION
        self._until_s = -np.inf

    def act(self, t_s: float) -> int:
        """Return the action to apply at time ``t_s``, drawing a new one when the hold ends."""
        if t_s >= self._until_s:
            self._action = int(self._rng.integers(self._n))
            self._until_s = t_s + float(self._rng.uniform(self._lo, self._hi))
        return self._action
