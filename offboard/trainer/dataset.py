"""A robot's stored stream as arrays: what identification, offline learning and export read.

:func:`robot_arrays` walks one robot's episodes (the store's ``episodes`` table, in stream
order) and returns, per sample kept, the command u = (v, phi), each object's features
(NaN rows where it was not visible), the episode id, the logged action, reward and
whether the sample ended its episode at a terminal event. Samples of modes outside
``modes`` (failsafe and stop steps) are left out; an episode is split where they were,
since a window must not span the gap.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.trainer.store import Store, decode_objects
from cvarl.shared.features import FEATURE_NAMES

__all__ = ["RobotArrays", "robot_arrays"]


@dataclass(frozen=True)
class RobotArrays:
    """One robot's samples as arrays (N rows, stream order).

    Attributes:
        u: Commands (v, phi), shape (N, 2).
        y: Per object name, features, shape (N, q); NaN rows: not visible.
        kinds: Per object name, its feature kind.
        episode: Episode ids 0, 1, ..., shape (N,).
        action: Logged action indices, shape (N,).
        reward: Logged rewards (0 where none), shape (N,).
        terminal: True where a terminal event ended the episode, shape (N,).
        t_s: The robot's frame times, shape (N,).
    """

    u: NDArray[np.float64]
    y: dict[str, NDArray[np.float64]]
    kinds: dict[str, str]
    episode: NDArray[np.int64]
    action: NDArray[np.int64]
    reward: NDArray[np.float64]
    terminal: NDArray[np.bool_]
    t_s: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.u)


def robot_arrays(
    store: Store, robot: str, *, modes: Sequence[str] = ("explore", "greedy")
) -> RobotArrays:
    """Return a robot's contiguous (acked) samples as arrays.

    Args:
        store: An open store.
        robot: Robot id.
        modes: Sample modes kept.
    """
    keep = set(modes)
    u, action, reward, terminal, episode, t_s = [], [], [], [], [], []
    rows_y: dict[str, list[tuple[float, ...] | None]] = {}
    kinds: dict[str, str] = {}
    episode_id = -1
    for ep in store.episodes(robot):
        cursor = store.db.execute(
            "SELECT seq, t_s, v, phi, action, reward, event, mode, objects FROM samples "
            "WHERE robot = ? AND boot = ? AND seq BETWEEN ? AND ? ORDER BY seq",
            (robot, ep["boot"], ep["first_seq"], ep["last_seq"]),
        )
        split = True
        ends = ep["last_seq"] if ep["closed"] and ep["event"] is not None else None
        for seq, t, v, phi, act, rew, _event, mode, blob in cursor:
            if mode not in keep:
                split = True
                continue
            if split:
                episode_id += 1
                split = False
            objects = decode_objects(blob)
            n = len(u)
            for name, (kind, _y) in objects.items():
                if name not in rows_y:
                    rows_y[name] = [None] * n
                    kinds[name] = kind
            for name, column in rows_y.items():
                column.append(objects[name][1] if name in objects else None)
            u.append((v, phi))
            action.append(act)
            reward.append(rew or 0.0)
            terminal.append(seq == ends)
            episode.append(episode_id)
            t_s.append(t)
    y = {
        name: _feature_rows(column, len(FEATURE_NAMES[kinds[name]]))
        for name, column in rows_y.items()
    }
    return RobotArrays(
        u=np.asarray(u, dtype=np.float64).reshape(-1, 2),
        y=y,
        kinds=kinds,
        episode=np.asarray(episode, dtype=np.int64),
        action=np.asarray(action, dtype=np.int64),
        reward=np.asarray(reward, dtype=np.float64),
        terminal=np.asarray(terminal, dtype=bool),
        t_s=np.asarray(t_s, dtype=np.float64),
    )


def _feature_rows(column: list[tuple[float, ...] | None], q: int) -> NDArray[np.float64]:
    out = np.full((len(column), q), np.nan)
    for i, y in enumerate(column):
        if y is not None:
            out[i] = y
    return out
