"""The robot's discrete actions: the paper's 7 motor commands u = [v, phi].

v is the drive velocity and phi the steering angle, each quantized to {-1, 0, 1}
(Uchibe et al. 1998, §4). phi = +1 steers left (counter-clockwise seen from above). The
table is data: the index of a row is the action index used in Q-tables, messages and
bundles.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["ACTION_NAMES", "ACTION_TABLE", "STOP_ACTION", "action_vector"]

ACTION_NAMES: tuple[str, ...] = (
    "forward",
    "forward_left",
    "forward_right",
    "stop",
    "backward",
    "backward_left",
    "backward_right",
)

#: (v, phi) per action index, shape (7, 2).
ACTION_TABLE: tuple[tuple[int, int], ...] = (
    (1, 0),
    (1, 1),
    (1, -1),
    (0, 0),
    (-1, 0),
    (-1, 1),
    (-1, -1),
)


#: Index of (0, 0), the stop command, in the action table.
STOP_ACTION = ACTION_TABLE.index((0, 0))


def action_vector(index: int) -> NDArray[np.float64]:
    """Return u = [v, phi] of an action index as a float vector of shape (2,).

    Raises:
        IndexError: If ``index`` is not in 0..6.
    """
    if not 0 <= index < len(ACTION_TABLE):
        raise IndexError(f"action index {index}: expected 0..{len(ACTION_TABLE) - 1}")
    return np.asarray(ACTION_TABLE[index], dtype=np.float64)
