"""Scripted agents and reference policies that act on the true world state.

Every behaviour is an object with ``reset(seed)`` and ``act(truth) -> action index`` (an
index into :data:`cvarl.shared.actions.ACTION_TABLE`). ``truth`` is the mapping
:meth:`cvarl.sim.world.World.truth` returns, or an env's ``info`` (which holds the same
keys): ``pose`` (x_m, y_m, heading_rad) of the robot that acts, ``ball``
(x_m, y_m, vx_mps, vy_mps), ``other`` (the other robot's pose or ``None``) and ``goal``
(``x_m``, ``y_left_m``, ``y_right_m``, ...).

Scripted agents (the other robot in the paper's set-ups):

- :class:`Stationary` — always stops.
- :class:`RandomHeld` — random actions held for random durations ("random walk").
- :class:`MoveToBall` — steers at the ball and drives into it.
- :class:`Kicker` aimed at ``"other"`` — a passer: gets behind the ball and kicks it
  towards the other robot, then waits, so the ball arrives rolling.

References every learner is judged against: the floor, do-nothing (:class:`Stationary`)
and random-held-action (:class:`RandomHeld` over all 7 actions); the ceiling, the
hand-coded true-state shooter (:class:`Kicker` aimed at ``"goal"``) and passer.
:func:`make_behavior` builds any of them by name (:data:`BEHAVIORS`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from cvarl.shared.errors import ConfigError
from cvarl.sim.config import SimConfig

__all__ = [
    "BEHAVIORS",
    "Behavior",
    "Kicker",
    "MoveToBall",
    "RandomHeld",
    "Stationary",
    "make_behavior",
    "steer_to",
]

#: Look-ahead of the kicker's pure pursuit along its kicking line.
_LOOKAHEAD_M = 0.35
#: The kicker is lined up within this heading error and lateral offset from its line.
_ALIGN_RAD = 0.15
_ALIGN_M = 0.2
#: Heading tolerance while driving through the ball at the target.
_AIM_RAD = 0.05

FORWARD, FORWARD_LEFT, FORWARD_RIGHT, STOP, BACKWARD, BACKWARD_LEFT, BACKWARD_RIGHT = range(7)


class Behavior(Protocol):
    """What every scripted agent and reference policy offers."""

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode; ``seed`` seeds any randomness."""

    def act(self, truth: Mapping[str, Any]) -> int:
        """Return the action index for the current true state."""


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def steer_to(pose: Sequence[float], x: float, y: float, *, tolerance_rad: float = 0.12) -> int:
    """Return the action that drives a car-like robot at ``pose`` towards (x, y).

    Straight ahead within ``tolerance_rad``; otherwise forward-left/right; a target far
    behind is turned towards by reversing with the opposite steering.
    """
    bearing = _wrap(math.atan2(y - pose[1], x - pose[0]) - pose[2])
    if abs(bearing) <= tolerance_rad:
        return FORWARD
    if abs(bearing) > 2.4:
        return BACKWARD_RIGHT if bearing > 0 else BACKWARD_LEFT
    return FORWARD_LEFT if bearing > 0 else FORWARD_RIGHT


class Stationary:
    """Always stops (the do-nothing reference)."""

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset."""

    def act(self, truth: Mapping[str, Any]) -> int:
        """Return stop."""
        return STOP


class RandomHeld:
    """Random actions, each held for a random number of steps.

    Args:
        actions: Action indices to choose from (uniformly).
        hold_steps: (lo, hi), inclusive, the number of steps each choice is held.

    Raises:
        ConfigError: If ``actions`` is empty or ``hold_steps`` is not 1 <= lo <= hi.
    """

    def __init__(
        self, actions: Sequence[int] = tuple(range(7)), hold_steps: tuple[int, int] = (3, 15)
    ) -> None:
        if not actions or any(not 0 <= a < 7 for a in actions):
            raise ConfigError(f"actions: expected indices in 0..6, got {actions!r}")
        if not 1 <= hold_steps[0] <= hold_steps[1]:
            raise ConfigError(f"hold_steps: expected 1 <= lo <= hi, got {hold_steps!r}")
        self.actions = tuple(actions)
        self.hold_steps = hold_steps
        self.reset(None)

    def reset(self, seed: int | None = None) -> None:
        """Reseed and forget the held action."""
        self._rng = np.random.default_rng(seed)
        self._left = 0
        self._action = STOP

    def act(self, truth: Mapping[str, Any] | None = None) -> int:
        """Return the held action, drawing a new one and a new duration when it runs out."""
        if self._left <= 0:
            self._action = self.actions[int(self._rng.integers(len(self.actions)))]
            self._left = int(self._rng.integers(self.hold_steps[0], self.hold_steps[1] + 1))
        self._left -= 1
        return self._action


class MoveToBall:
    """Steers at the ball and drives into it (the paper's "move to the ball" agent)."""

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset."""

    def act(self, truth: Mapping[str, Any]) -> int:
        """Return the action that heads for the ball."""
        bx, by = truth["ball"][0], truth["ball"][1]
        return steer_to(truth["pose"], bx, by)


class Kicker:
    """A hand-coded true-state kicker: gets behind the ball and pushes it at a target.

    It predicts where the rolling ball will be when it gets there (constant rolling
    deceleration), drives onto the line from the target through that spot, and
    once it is behind the ball and lined up drives through the ball towards the target.
    Until then it follows the line by pure pursuit, keeping its front off the ball.

    Args:
        target: ``"goal"`` (the goal-mouth centre: the shooter) or ``"other"`` (the other
            robot: the passer).
        speed_mps: The robot's top speed, for the interception time.
        decel_mps2: The ball's rolling deceleration, for its prediction.
        contact_m: Distance from the robot's centre to the ball's centre when its front
            touches the ball (half the robot's length plus the ball's radius).
        wait_after_kick: Stop while the ball rolls towards the target (a passer lets it
            arrive rolling instead of chasing it).

    Raises:
        ConfigError: If ``target`` is not ``"goal"`` or ``"other"``.
    """

    def __init__(
        self,
        target: str = "goal",
        *,
        speed_mps: float = 0.6,
        decel_mps2: float = 0.15,
        contact_m: float = 0.325,
        wait_after_kick: bool = False,
    ) -> None:
        if target not in ("goal", "other"):
            raise ConfigError(f"target: expected 'goal' or 'other', got {target!r}")
        self.target = target
        self.speed_mps = speed_mps
        self.decel_mps2 = decel_mps2
        self.contact_m = contact_m
        self.wait_after_kick = wait_after_kick

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the kicker is deterministic and has no memory."""

    def _predict(self, ball: Sequence[float], t_s: float) -> tuple[float, float]:
        bx, by, vx, vy = ball
        speed = math.hypot(vx, vy)
        if speed < 1e-6:
            return bx, by
        t = min(t_s, speed / self.decel_mps2)
        travel = speed * t - 0.5 * self.decel_mps2 * t * t
        return bx + vx / speed * travel, by + vy / speed * travel

    def act(self, truth: Mapping[str, Any]) -> int:
        """Return the next action of the approach-and-push controller."""
        pose, ball = truth["pose"], truth["ball"]
        if self.target == "goal":
            # Aim behind the goal line, so a ball lying in the mouth is still pushed in.
            tx, ty = truth["goal"]["x_m"] + truth["goal"]["depth_m"], 0.0
        else:
            if truth["other"] is None:
                return STOP
            tx, ty = truth["other"][0], truth["other"][1]
        rx, ry = pose[0], pose[1]
        t_s = math.hypot(ball[0] - rx, ball[1] - ry) / self.speed_mps
        bx, by = self._predict(ball, t_s)
        ex, ey = tx - bx, ty - by
        dist = math.hypot(ex, ey) or 1e-9
        ex, ey = ex / dist, ey / dist
        wx, wy = rx - bx, ry - by
        behind = -(wx * ex + wy * ey)  # > 0: the robot is on the far side from the target
        lateral = wx * -ey + wy * ex
        if self.wait_after_kick and ball[2] * ex + ball[3] * ey > 0.25 and behind > 0:
            return STOP
        heading_err = _wrap(math.atan2(ey, ex) - pose[2])
        c = self.contact_m
        if behind < 0.6 * c:
            # Beside or in front of the ball: go round it on the near side, well clear.
            side = 1.0 if lateral >= 0 else -1.0
            ax = bx - (c + 0.15) * ex + side * -ey * (c + 0.1)
            ay = by - (c + 0.15) * ey + side * ex * (c + 0.1)
            return steer_to(pose, ax, ay)
        if abs(heading_err) < _ALIGN_RAD and abs(lateral) < _ALIGN_M:
            # Lined up: drive through the ball at the target.
            return steer_to(pose, tx, ty, tolerance_rad=_AIM_RAD)
        # Pure pursuit along the line through the ball to the target; the carrot runs ahead
        # of the robot but keeps its front off the ball until it is lined up.
        carrot = max(behind - _LOOKAHEAD_M, c + 1.5 * abs(lateral))
        return steer_to(pose, bx - carrot * ex, by - carrot * ey, tolerance_rad=0.05)


def _kicker(target: str, wait_after_kick: bool) -> Callable[[SimConfig], Behavior]:
    def build(config: SimConfig) -> Behavior:
        return Kicker(
            target,
            speed_mps=config.robot.max_speed_mps,
            decel_mps2=config.ball.rolling_decel_mps2,
            contact_m=config.robot.length_m / 2 + config.ball.radius_m,
            wait_after_kick=wait_after_kick,
        )

    return build


#: Behaviour name -> factory taking the simulator config (for speeds and decelerations).
BEHAVIORS: Mapping[str, Callable[[SimConfig], Behavior]] = {
    "stationary": lambda config: Stationary(),
    "do_nothing": lambda config: Stationary(),
    "random_walk": lambda config: RandomHeld(hold_steps=(10, 40)),
    "random_held": lambda config: RandomHeld(),
    "move_to_ball": lambda config: MoveToBall(),
    "shooter": _kicker("goal", wait_after_kick=False),
    "passer": _kicker("other", wait_after_kick=True),
}


def make_behavior(name: str, config: SimConfig | None = None) -> Behavior:
    """Build a behaviour by name (a key of :data:`BEHAVIORS`).

    Args:
        name: The behaviour's name.
        config: The simulator's settings (default :class:`SimConfig`).

    Raises:
        ConfigError: If ``name`` is unknown.
    """
    try:
        factory = BEHAVIORS[name]
    except KeyError:
        raise ConfigError(f"behavior {name!r}: expected one of {sorted(BEHAVIORS)}") from None
    return factory(config or SimConfig())
