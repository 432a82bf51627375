"""The hand-coded controllers over N envs at once: true state as arrays in, N actions out.

Each class here is one controller of :mod:`cvarl.sim.behaviors` run for every env of a
batch in one call of vectorised numpy, and picks exactly the scalar controller's action,
action for action (``tests/sim/test_batch_behaviors.py`` checks it on recorded states)::

    teacher = make_batch_behavior("passer", config, n_envs=64)
    teacher.reset(np.arange(64), seeds)            # env i starts its trial of seeds[i]
    truth = world_truth(world, robot=1, other=0)   # or BatchFleetEnv.batch_truth()
    actions = teacher.act(truth)                   # (64,) indices into ACTION_TABLE
    teacher.executed(actions)                      # the actions applied (its memory)

The protocol (:class:`BatchBehavior`) mirrors the scalar one: ``reset(index, seeds)``
starts the envs ``index`` as ``reset(seed)`` would, drawing from the same seeds (a patrol's
legs, a crossing's speed, a random walk's actions), so a trial plays the same way in
both; ``act(truth, index)`` answers for the envs ``index`` (default all) from a
:class:`BatchTruth` holding their rows; ``executed(actions, index)`` tells a controller
that remembers (``remembers``: the passer) what was applied. A memoryless one may be asked
only where its action is needed, as :func:`~cvarl.sim.behaviors.remembers` allows.

:func:`batch_behavior` builds the batched twin of a scalar controller (taking its settings
from it), :func:`make_batch_behavior` one by name as
:func:`~cvarl.sim.behaviors.make_behavior` does.

The geometry they share lives in :mod:`cvarl.sim.batch_kinematics`, the passer (the one
that remembers) in :mod:`cvarl.sim.batch_passer`, the truth rows and the protocol in
:mod:`cvarl.sim.batch_truth`. Shared with the scalar controllers: the constants,
:func:`~cvarl.sim.behaviors.steer_to`, ``_go_round`` and ``_wrap``,
:func:`~cvarl.sim.behaviors.patrol_action` and :func:`~cvarl.sim.behaviors.crossing_action`,
which take floats or arrays alike.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.errors import ConfigError
from cvarl.sim import behaviors as bh
from cvarl.sim.batch_kinematics import hypot, intercept, nonzero, select
from cvarl.sim.batch_passer import BatchPasser
from cvarl.sim.batch_truth import BatchBehavior, BatchController, BatchTruth
from cvarl.sim.behaviors import (
    STOP,
    Behavior,
    Crossing,
    Kicker,
    MoveToBall,
    Passer,
    Patrol,
    RandomHeld,
    Stationary,
    crossing_action,
    make_behavior,
    patrol_action,
    steer_to,
)
from cvarl.sim.config import SimConfig

__all__ = [
    "BatchCrossing",
    "BatchKicker",
    "BatchMoveToBall",
    "BatchPatrol",
    "BatchRandomHeld",
    "BatchStationary",
    "batch_behavior",
    "make_batch_behavior",
]


class BatchStationary(BatchController):
    """:class:`~cvarl.sim.behaviors.Stationary` for N envs: always stops."""

    def act(self, truth: BatchTruth | None = None, index: ArrayLike | None = None) -> NDArray:
        """Return stop for every env asked."""
        return np.full(len(self._rows(truth, index)), STOP, dtype=np.int64)


class BatchMoveToBall(BatchController):
    """:class:`~cvarl.sim.behaviors.MoveToBall` for N envs: heads for the ball."""

    def act(self, truth: BatchTruth, index: ArrayLike | None = None) -> NDArray[np.int64]:
        """Return the actions that head for the ball."""
        self._rows(truth, index)
        return steer_to(truth.pose.T, truth.ball[:, 0], truth.ball[:, 1])


class BatchRandomHeld(BatchController):
    """:class:`~cvarl.sim.behaviors.RandomHeld` for N envs, one generator per env.

    Args:
        held: The scalar controller whose ``actions`` and ``hold_steps`` it uses.
        n_envs: N.
    """

    def __init__(self, held: RandomHeld, n_envs: int) -> None:
        super().__init__(n_envs)
        self.actions = np.array(held.actions, dtype=np.int64)
        self.hold_steps = held.hold_steps
        self._rngs = [np.random.default_rng(None) for _ in range(n_envs)]
        self._left = np.zeros(n_envs, dtype=np.int64)
        self._action = np.full(n_envs, STOP, dtype=np.int64)

    def reset(self, index: ArrayLike, seeds: ArrayLike) -> None:
        """Reseed the envs' generators and forget their held actions."""
        for i, seed in zip(np.asarray(index).tolist(), np.asarray(seeds).tolist(), strict=True):
            self._rngs[i] = np.random.default_rng(seed)
        self._left[index] = 0
        self._action[index] = STOP

    def act(self, truth: BatchTruth | None = None, index: ArrayLike | None = None) -> NDArray:
        """Return the held actions, drawing new ones (and durations) where they run out."""
        rows = self._rows(truth, index)
        lo, hi = self.hold_steps
        for i in rows[self._left[rows] <= 0].tolist():
            rng = self._rngs[i]
            self._action[i] = self.actions[int(rng.integers(len(self.actions)))]
            self._left[i] = int(rng.integers(lo, hi + 1))
        self._left[rows] -= 1
        return self._action[rows]


class BatchPatrol(BatchController):
    """:class:`~cvarl.sim.behaviors.Patrol` for N envs (legs drawn as the scalar one's).

    Args:
        patrol: The scalar controller; its ``reset`` draws each env's leg and phase.
        n_envs: N.
    """

    def __init__(self, patrol: Patrol, n_envs: int) -> None:
        super().__init__(n_envs)
        self._draw = patrol
        self._leg = np.ones(n_envs, dtype=np.int64)
        self._step = np.zeros(n_envs, dtype=np.int64)
        for i in range(n_envs):
            self._redraw(i, None)

    def _redraw(self, i: int, seed: int | None) -> None:
        self._draw.reset(seed)
        self._leg[i], self._step[i] = self._draw.drawn

    def reset(self, index: ArrayLike, seeds: ArrayLike) -> None:
        """Draw the envs' leg lengths and phases as ``Patrol.reset(seed)`` does."""
        for i, seed in zip(np.asarray(index).tolist(), np.asarray(seeds).tolist(), strict=True):
            self._redraw(i, seed)

    def act(self, truth: BatchTruth | None = None, index: ArrayLike | None = None) -> NDArray:
        """Return each env's current leg's action: forward, then backward."""
        rows = self._rows(truth, index)
        actions = patrol_action(self._step[rows], self._leg[rows])
        self._step[rows] += 1
        return actions


class BatchCrossing(BatchController):
    """:class:`~cvarl.sim.behaviors.Crossing` for N envs (speeds drawn as the scalar one's).

    Args:
        crossing: The scalar controller; its ``field`` and ``reset`` draws are used.
        n_envs: N.
    """

    def __init__(self, crossing: Crossing, n_envs: int) -> None:
        super().__init__(n_envs)
        self._draw = crossing
        self.field = crossing.field
        self._fraction = np.ones(n_envs)
        self._direction = np.ones(n_envs)
        self._step = np.zeros(n_envs, dtype=np.int64)
        for i in range(n_envs):
            self._redraw(i, None)

    def _redraw(self, i: int, seed: int | None) -> None:
        self._draw.reset(seed)
        self._fraction[i], self._direction[i], self._step[i] = self._draw.drawn

    def reset(self, index: ArrayLike, seeds: ArrayLike) -> None:
        """Draw the envs' speeds and starting ways as ``Crossing.reset(seed)`` does."""
        for i, seed in zip(np.asarray(index).tolist(), np.asarray(seeds).tolist(), strict=True):
            self._redraw(i, seed)

    def act(self, truth: BatchTruth, index: ArrayLike | None = None) -> NDArray[np.int64]:
        """Return forward, backward or stop per env, turning back where a wall is near."""
        rows = self._rows(truth, index)
        x, y, heading = truth.pose.T
        actions, self._direction[rows] = crossing_action(
            x, y, heading, self._direction[rows], self._step[rows], self._fraction[rows], self.field
        )
        self._step[rows] += 1
        return actions.astype(np.int64)


class BatchKicker(BatchController):
    """:class:`~cvarl.sim.behaviors.Kicker` for N envs (the shooter aims at ``"goal"``).

    Args:
        kicker: The scalar controller whose target and ball handling it uses.
        n_envs: N.
    """

    def __init__(self, kicker: Kicker, n_envs: int) -> None:
        super().__init__(n_envs)
        self.target = kicker.target
        self.speed_mps = kicker.speed_mps
        self.decel_mps2 = kicker.decel_mps2
        self.contact_m = kicker.contact_m

    def act(self, truth: BatchTruth, index: ArrayLike | None = None) -> NDArray[np.int64]:
        """Return every asked env's next action of the approach-and-push controller."""
        rows = self._rows(truth, index)
        pose, ball = truth.pose, truth.ball
        if self.target == "goal":
            # Aim behind the goal line, so a ball lying in the mouth is still pushed in.
            tx, ty = truth.goal["x_m"] + truth.goal["depth_m"], 0.0
        elif truth.other is None:
            return np.full(len(rows), STOP, dtype=np.int64)
        else:
            tx, ty = truth.other[:, 0], truth.other[:, 1]
        rx, ry, h = pose.T
        bx, by = intercept(rx, ry, ball, self.speed_mps, self.decel_mps2, self.contact_m)
        ex, ey = tx - bx, ty - by
        dist = nonzero(hypot(ex, ey))
        ex, ey = ex / dist, ey / dist
        wx, wy = rx - bx, ry - by
        behind = -(wx * ex + wy * ey)  # > 0: the robot is on the far side from the target
        lateral = wx * -ey + wy * ex
        heading_err = bh._wrap(np.arctan2(ey, ex) - h)
        c = self.contact_m
        lined = (abs(heading_err) < bh._ALIGN_RAD) & (abs(lateral) < bh._ALIGN_M)
        carrot = np.maximum(behind - bh._LOOKAHEAD_M, c + 1.5 * abs(lateral))
        return select(
            [behind < 0.6 * c, lined],
            [
                bh._go_round(pose.T, bx, by, ex, ey, lateral, c),
                steer_to(pose.T, tx, ty, tolerance_rad=bh._AIM_RAD),
            ],
            steer_to(pose.T, bx - carrot * ex, by - carrot * ey, tolerance_rad=0.05),
        )


#: Scalar controller class -> its batched twin's builder (the scalar one, N).
_BATCHED: Mapping[type, Callable[[Any, int], BatchBehavior]] = {
    Stationary: lambda behavior, n: BatchStationary(n),
    MoveToBall: lambda behavior, n: BatchMoveToBall(n),
    RandomHeld: BatchRandomHeld,
    Patrol: BatchPatrol,
    Crossing: BatchCrossing,
    Kicker: BatchKicker,
    Passer: BatchPasser,
}


def batch_behavior(behavior: Behavior, n_envs: int) -> BatchBehavior:
    """Return the batched twin of a scalar controller, with its settings, for N envs.

    The twin uses ``behavior`` for its settings and, for a patrol or a crossing, for
    its draws (it resets it).

    Raises:
        ConfigError: If there is no batched twin of ``behavior``'s class, or
            ``n_envs`` < 1.
    """
    try:
        build = _BATCHED[type(behavior)]
    except KeyError:
        known = sorted(cls.__name__ for cls in _BATCHED)
        raise ConfigError(
            f"batch_behavior: no batched controller for {type(behavior).__name__}; "
            f"expected one of {known}"
        ) from None
    return build(behavior, n_envs)


def make_batch_behavior(name: str, config: SimConfig | None, n_envs: int) -> BatchBehavior:
    """Build a batched controller by name, as :func:`~cvarl.sim.behaviors.make_behavior`.

    Args:
        name: The controller's name (a key of :data:`~cvarl.sim.behaviors.BEHAVIORS`).
        config: The simulator's settings (default :class:`SimConfig`).
        n_envs: N, the envs it plays in.

    Raises:
        ConfigError: If ``name`` is unknown or ``n_envs`` < 1.
    """
    return batch_behavior(make_behavior(name, config), n_envs)
