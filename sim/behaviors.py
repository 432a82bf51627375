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
- :class:`Patrol` — drives to and fro along a line (the Pass task's receiver).
- :class:`Crossing` — crosses the field at a speed drawn per episode, turning back at the
  walls (the moving-receiver Pass task's receiver, ``cvarl/PassMoving-v0``).
- :class:`Passer` — gets behind the ball and kicks (or dribbles) it into the moving other
  robot, then waits while the ball rolls into it.

References every learner is judged against: the floor, do-nothing (:class:`Stationary`)
and random-held-action (:class:`RandomHeld` over all 7 actions); the ceiling, the
hand-coded true-state shooter (:class:`Kicker` aimed at ``"goal"``) and passer
(:class:`Passer`; ``passer_still`` is the same passer assuming the receiver stands still).
:func:`make_behavior` builds any of them by name (:data:`BEHAVIORS`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.sim.config import SimConfig
from cvarl.sim.field import Field

__all__ = [
    "BEHAVIORS",
    "Behavior",
    "Crossing",
    "Kicker",
    "MoveToBall",
    "Passer",
    "Patrol",
    "RandomHeld",
    "Stationary",
    "crossing_action",
    "make_behavior",
    "patrol_action",
    "play_episode",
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

    def executed(self, action: int) -> None:
        """Learn which action was applied after the last :meth:`act` (another may drive)."""


class _Memoryless:
    """Base of the behaviours whose next action does not depend on the last one applied."""

    def executed(self, action: int) -> None:
        """Ignore the applied action: nothing here depends on it."""


def remembers(behavior: Behavior) -> bool:
    """Whether a behaviour's next action depends on the steps before (it must see each one).

    A memoryless one (a kicker, a patrol) may be asked only when its action is needed.
    """
    return not isinstance(behavior, _Memoryless)


def _ball_handling(config: SimConfig) -> dict[str, float]:
    """Return the kicker's and passer's knowledge of the robot and ball, as keywords.

    These are the robot's top speed, the ball's rolling deceleration and the distance
    from the robot's centre to the ball's at contact (half the robot's length plus the
    ball's radius).
    """
    return {
        "speed_mps": config.robot.max_speed_mps,
        "decel_mps2": config.ball.rolling_decel_mps2,
        "contact_m": config.robot.length_m / 2 + config.ball.radius_m,
    }


#: The kicker's and passer's defaults: the simulator's default robot and ball.
_DEFAULT_HANDLING = _ball_handling(SimConfig())


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _roll(ball: Sequence[float], t_s: float, decel_mps2: float) -> tuple[float, float]:
    """Return where a ball (x, y, vx, vy) rolling at constant deceleration is after t_s."""
    bx, by, vx, vy = ball
    speed = math.hypot(vx, vy)
    if speed < 1e-6:
        return bx, by
    t = min(t_s, speed / decel_mps2)
    travel = speed * t - 0.5 * decel_mps2 * t * t
    return bx + vx / speed * travel, by + vy / speed * travel


#: Fixed-point steps of the interception estimate (it settles within a few).
_INTERCEPT_STEPS = 4


def _roll_time(speed_mps: float, distance_m: float, decel_mps2: float) -> float:
    """Return how long a ball rolling at ``speed_mps`` takes to cover ``distance_m``.

    At constant deceleration; a ball that stops short takes the time it rolls for.
    """
    rest = math.sqrt(max(speed_mps * speed_mps - 2.0 * decel_mps2 * distance_m, 0.0))
    return (speed_mps - rest) / decel_mps2


def _intercept(
    pose: Sequence[float],
    ball: Sequence[float],
    speed_mps: float,
    decel_mps2: float,
    contact_m: float,
) -> tuple[float, float]:
    """Return where the rolling ball will be when a robot at ``pose`` can first touch it.

    The time to reach the ball is its distance, less the contact distance, at top speed;
    the distance is measured to where the ball will have rolled by then, so the estimate
    is iterated instead of taken once from where the ball is now.
    """
    bx, by = ball[0], ball[1]
    for _ in range(_INTERCEPT_STEPS):
        reach_m = max(math.hypot(bx - pose[0], by - pose[1]) - contact_m, 0.0)
        bx, by = _roll(ball, reach_m / speed_mps, decel_mps2)
    return bx, by


#: :func:`steer_to`'s action by how far the target is off the heading (row: within the
#: tolerance, ahead, far behind) and on which side (column: right, left).
_STEERING = np.array(
    [[FORWARD, FORWARD], [FORWARD_RIGHT, FORWARD_LEFT], [BACKWARD_LEFT, BACKWARD_RIGHT]]
)


def steer_to(pose: Sequence[Any], x: Any, y: Any, *, tolerance_rad: float = 0.12) -> Any:
    """Return the action that drives a car-like robot at ``pose`` towards (x, y).

    Straight ahead within ``tolerance_rad``; otherwise forward-left/right; a target far
    behind is turned towards by reversing with the opposite steering.

    Floats give an int; arrays (``pose`` as three arrays x, y, heading, one entry per robot,
    and x, y alike) give an int array. ``math.atan2`` and ``np.arctan2`` agree bit for bit.
    """
    dx, dy = x - pose[0], y - pose[1]
    many = isinstance(dx, np.ndarray)
    bearing = _wrap((np.arctan2 if many else math.atan2)(dy, dx) - pose[2])
    off = abs(bearing)
    action = _STEERING[(off > tolerance_rad) * (1 + (off > 2.4)), (bearing > 0) * 1]
    return action if many else int(action)


class Stationary(_Memoryless):
    """Always stops (the do-nothing reference)."""

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset."""

    def act(self, truth: Mapping[str, Any]) -> int:
        """Return stop."""
        return STOP


class RandomHeld(_Memoryless):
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


class Patrol(_Memoryless):
    """Drives to and fro along a straight line: a moving robot whose past predicts it.

    Each episode draws a leg length and a phase; the robot then drives forward for a leg,
    back for a leg, and so on (in the Pass task it starts side-on to the learner, so it
    crosses the line of the pass). Its position in the image does not say which way it
    goes next; a short history of it does.

    Args:
        leg_steps: (lo, hi), inclusive, the control steps of one leg, drawn per episode.

    Raises:
        ConfigError: If ``leg_steps`` is not 1 <= lo <= hi.
    """

    def __init__(self, leg_steps: tuple[int, int] = (15, 30)) -> None:
        if not 1 <= leg_steps[0] <= leg_steps[1]:
            raise ConfigError(f"leg_steps: expected 1 <= lo <= hi, got {leg_steps!r}")
        self.leg_steps = leg_steps
        self.reset(None)

    def reset(self, seed: int | None = None) -> None:
        """Draw the leg length and the phase of a new episode."""
        rng = np.random.default_rng(seed)
        self._leg_steps = int(rng.integers(self.leg_steps[0], self.leg_steps[1] + 1))
        self._step = int(rng.integers(2 * self._leg_steps))

    @property
    def drawn(self) -> tuple[int, int]:
        """This episode's (leg length in steps, current step of the patrol)."""
        return self._leg_steps, self._step

    def act(self, truth: Mapping[str, Any] | None = None) -> int:
        """Return the current leg's action: forward, then backward."""
        action = patrol_action(self._step, self._leg_steps)
        self._step += 1
        return action


def patrol_action(step: Any, leg_steps: Any) -> Any:
    """Return :class:`Patrol`'s action at ``step`` with legs of ``leg_steps``.

    Forward on even legs, backward on odd ones; ints give an int, integer arrays an array.
    """
    return FORWARD + (BACKWARD - FORWARD) * ((step // leg_steps) % 2)


#: Crossing: the receiver turns back where the point this far along its way comes within
#: ``_CROSS_WALL_M`` of a wall (its footprint's circumradius is 0.30 m, and starts lie
#: 0.35 m inside, so no start turns back and forth on the spot).
_CROSS_AHEAD_M = 0.05
_CROSS_WALL_M = 0.3


class Crossing(_Memoryless):
    """Crosses the field at a steady speed drawn per episode, turning back at the walls.

    The paper's "moving goal" for passing: in the moving-receiver Pass task it starts
    side-on to the learner, so it crosses the line of the pass and a pass must lead it.
    A car-like robot drives at its top speed or not at all, so a speed s below the top
    speed v_max is a duty cycle: it drives on the steps k where floor((k + 1) s / v_max)
    passes an integer (Bresenham's rule), else stops, which is s on average to within one
    step's travel (0.02 m at 30 Hz). Each episode draws s and the way it starts (forward
    or backward along its heading); it reverses wherever going on would bring it within
    ``_CROSS_WALL_M`` of a wall, so it stays inside the field.

    Args:
        field: The field whose walls it turns back at.
        max_speed_mps: The robot's top speed (|v| = 1).
        speed_mps: (lo, hi) of the speed drawn uniformly per episode.

    Raises:
        ConfigError: If ``speed_mps`` is not 0 < lo <= hi <= ``max_speed_mps``.
    """

    def __init__(
        self, field: Field, max_speed_mps: float, speed_mps: tuple[float, float] = (0.3, 0.6)
    ) -> None:
        if not 0 < speed_mps[0] <= speed_mps[1] <= max_speed_mps:
            raise ConfigError(
                f"speed_mps: expected 0 < lo <= hi <= the top speed {max_speed_mps}, "
                f"got {speed_mps!r}"
            )
        self.field = field
        self.max_speed_mps = max_speed_mps
        self.speed_mps = speed_mps
        self.reset(None)

    def reset(self, seed: int | None = None) -> None:
        """Draw the speed and the starting way of a new episode."""
        rng = np.random.default_rng(seed)
        self._fraction = float(rng.uniform(*self.speed_mps)) / self.max_speed_mps
        self._direction = 1.0 if rng.random() < 0.5 else -1.0
        self._step = 0

    @property
    def drawn(self) -> tuple[float, float, int]:
        """This episode's (speed / top speed, way: +1 forward or -1 backward, step)."""
        return self._fraction, self._direction, self._step

    def act(self, truth: Mapping[str, Any]) -> int:
        """Return forward, backward or stop, turning back where a wall is near."""
        x, y, heading = truth["pose"]
        action, direction = crossing_action(
            x, y, heading, self._direction, self._step, self._fraction, self.field
        )
        self._direction = float(direction)
        self._step += 1
        return int(action)


def crossing_action(
    x: Any, y: Any, heading: Any, direction: Any, step: Any, fraction: Any, field: Field
) -> tuple[Any, Any]:
    """Return :class:`Crossing`'s action and its way (+1 forward, -1 backward) at ``step``.

    Args:
        x: The robot's x in m.
        y: The robot's y in m.
        heading: The robot's heading in rad.
        direction: The way it went last step (+1 forward, -1 backward).
        step: Steps since the episode started (the duty cycle's count).
        fraction: Its speed as a fraction of the top speed, in (0, 1].
        field: The field whose walls it turns back at.

    Returns:
        ``(action, direction)``: floats give 0-d values, arrays (one entry per robot) give
        arrays.
    """
    ahead = direction * _CROSS_AHEAD_M
    clear = field.inside(x + ahead * np.cos(heading), y + ahead * np.sin(heading), _CROSS_WALL_M)
    direction = np.where(clear, direction, -direction)
    drive = np.floor((step + 1) * fraction) > np.floor(step * fraction)
    return np.where(drive, np.where(direction > 0, FORWARD, BACKWARD), STOP), direction


class MoveToBall(_Memoryless):
    """Steers at the ball and drives into it (the paper's "move to the ball" agent)."""

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset."""

    def act(self, truth: Mapping[str, Any]) -> int:
        """Return the action that heads for the ball."""
        bx, by = truth["ball"][0], truth["ball"][1]
        return steer_to(truth["pose"], bx, by)


class Kicker(_Memoryless):
    """A hand-coded true-state kicker: gets behind the ball and pushes it at a target.

    It predicts where the rolling ball will be when it gets there (constant rolling
    deceleration), drives onto the line from the target through that spot, and
    once it is behind the ball and lined up drives through the ball towards the target.
    Until then it follows the line by pure pursuit, keeping its front off the ball.

    Args:
        target: ``"goal"`` (the goal-mouth centre: the shooter) or ``"other"`` (the other
            robot, taken where it stands; :class:`Passer` is the passer).
        speed_mps: The robot's top speed, for the interception time.
        decel_mps2: The ball's rolling deceleration, for its prediction.
        contact_m: Distance from the robot's centre to the ball's centre when its front
            touches the ball (half the robot's length plus the ball's radius).

    Raises:
        ConfigError: If ``target`` is not ``"goal"`` or ``"other"``.
    """

    def __init__(
        self,
        target: str = "goal",
        *,
        speed_mps: float = _DEFAULT_HANDLING["speed_mps"],
        decel_mps2: float = _DEFAULT_HANDLING["decel_mps2"],
        contact_m: float = _DEFAULT_HANDLING["contact_m"],
    ) -> None:
        if target not in ("goal", "other"):
            raise ConfigError(f"target: expected 'goal' or 'other', got {target!r}")
        self.target = target
        self.speed_mps = speed_mps
        self.decel_mps2 = decel_mps2
        self.contact_m = contact_m

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the kicker is deterministic and has no memory."""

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
        bx, by = _intercept(pose, ball, self.speed_mps, self.decel_mps2, self.contact_m)
        ex, ey = tx - bx, ty - by
        dist = math.hypot(ex, ey) or 1e-9
        ex, ey = ex / dist, ey / dist
        wx, wy = rx - bx, ry - by
        behind = -(wx * ex + wy * ey)  # > 0: the robot is on the far side from the target
        lateral = wx * -ey + wy * ex
        heading_err = _wrap(math.atan2(ey, ex) - pose[2])
        c = self.contact_m
        if behind < 0.6 * c:
            # Beside or in front of the ball: go round it on the near side, well clear.
            return _go_round(pose, bx, by, ex, ey, lateral, c)
        if abs(heading_err) < _ALIGN_RAD and abs(lateral) < _ALIGN_M:
            # Lined up: drive through the ball at the target.
            return steer_to(pose, tx, ty, tolerance_rad=_AIM_RAD)
        # Pure pursuit along the line through the ball to the target; the carrot runs ahead
        # of the robot but keeps its front off the ball until it is lined up.
        carrot = max(behind - _LOOKAHEAD_M, c + 1.5 * abs(lateral))
        return steer_to(pose, bx - carrot * ex, by - carrot * ey, tolerance_rad=0.05)


#: Passer: how far ahead it extrapolates the receiver's motion by default (a random walker
#: turns often, a patrol's legs last 0.5-1 s).
_LEAD_CAP_S = 0.15
#: Passer: what it knows of each receiver's motion (keywords of :class:`Passer`), where
#: the defaults do not fit: a crossing receiver keeps its course until a wall and turns
#: back there, and its duty cycle makes one step's velocity 0 or the top speed.
_RECEIVER_MOTION: Mapping[str, Mapping[str, Any]] = {
    "crossing": {
        "lead_cap_s": 4.0,
        "velocity_window_steps": 10,
        "turn_margin_m": _CROSS_WALL_M + _CROSS_AHEAD_M,
    }
}
#: Passer: bisection steps of the distance a receiver may go before it turns back.
_ROOM_STEPS = 20
#: Passer: speed of a ball the robot kicks at top speed (used for the flight time).
_KICK_MPS = 0.78
#: Passer: the ball's path passes this close to the receiver's centre: it will hit it.
_HIT_M = 0.28
#: Passer: with the ball closer than contact + this and not lined up, back off first.
_BACKOFF_M = 0.3
_BACKOFF_MAX_M = 1.0
#: Passer: once pushing, keep pushing within these errors (hysteresis of "lined up").
_KEEP_RAD = 0.5
_KEEP_M = 0.15
#: Passer: lateral line-up tolerance and the staging clearance from the walls.
_PASS_ALIGN_M = 0.12
_STAGE_WALL_M = 0.25
#: Passer: a ball running away from the robot faster than this is chased, not backed off.
_AWAY_MPS = 0.2
#: Passer: never drive at the receiver when its centre is closer than this.
_CLEAR_M = 0.7
#: Passer: steps of driving the other way after the world put the robot back (a wall).
_STUCK_STEPS = 10


class Passer:
    """A hand-coded true-state passer: kicks the ball so that it rolls into a moving robot.

    Each step it estimates the receiver's velocity from its last ``velocity_window_steps``
    + 1 poses, predicts where the rolling ball will be when it gets there, and aims where
    the receiver will be when a kicked ball reaches it (at most ``lead_cap_s`` ahead: a
    random walker changes course often). Near a wall it turns the kicking line until the
    spot behind the ball lies inside the field. Then:

    - a ball it has touched that will roll into the receiver: stop and let it arrive;
    - too close to the ball to line up: back off (reversing turns it towards the line);
    - beside or in front of the ball: go round it; on the line: pure pursuit;
    - lined up: drive through the ball and keep pushing (dribbling) while still lined up,
      so a receiver out of one kick's range is reached in several;
    - put back by the world (against a wall): drive the other way for a moment;
    - never drives at the receiver within ``_CLEAR_M`` (a collision costs -0.8).

    Args:
        speed_mps: The robot's top speed, for the interception time.
        decel_mps2: The ball's rolling deceleration, for its prediction.
        contact_m: Distance from the robot's centre to the ball's centre when its front
            touches the ball (half the robot's length plus the ball's radius).
        control_hz: Control rate, for the receiver's velocity.
        field: The field, for kicking lines near the walls; ``None``: no walls.
        receiver_velocity: ``False``: assume the receiver stands still (aim at it and
            judge a rolling ball's hit where it is now), the ablation that shows whether a
            task needs the receiver's velocity.
        lead_cap_s: The longest time ahead it extrapolates the receiver's motion.
        velocity_window_steps: Steps the receiver's velocity is averaged over.
        turn_margin_m: The receiver turns back where its centre comes this close to a
            wall (:class:`Crossing`), so its predicted path folds back there; ``None``:
            it goes straight on. Needs ``field``.

    Raises:
        ConfigError: If ``lead_cap_s`` < 0, ``velocity_window_steps`` < 1, or
            ``turn_margin_m`` is given without a ``field``.
    """

    def __init__(
        self,
        *,
        speed_mps: float = _DEFAULT_HANDLING["speed_mps"],
        decel_mps2: float = _DEFAULT_HANDLING["decel_mps2"],
        contact_m: float = _DEFAULT_HANDLING["contact_m"],
        control_hz: float = 30.0,
        field: Field | None = None,
        receiver_velocity: bool = True,
        lead_cap_s: float = _LEAD_CAP_S,
        velocity_window_steps: int = 1,
        turn_margin_m: float | None = None,
    ) -> None:
        if turn_margin_m is not None and field is None:
            raise ConfigError("turn_margin_m: expected a field to turn back at, got field=None")
        if not lead_cap_s >= 0:
            raise ConfigError(f"lead_cap_s: expected >= 0, got {lead_cap_s!r}")
        if not (isinstance(velocity_window_steps, int) and velocity_window_steps >= 1):
            raise ConfigError(
                f"velocity_window_steps: expected an integer >= 1, got {velocity_window_steps!r}"
            )
        self.speed_mps = speed_mps
        self.decel_mps2 = decel_mps2
        self.contact_m = contact_m
        self.control_hz = control_hz
        self.field = field
        self.receiver_velocity = receiver_velocity
        self.lead_cap_s = lead_cap_s
        self.velocity_window_steps = velocity_window_steps
        self.turn_margin_m = turn_margin_m
        self.reset(None)

    def reset(self, seed: int | None = None) -> None:
        """Forget the last episode (the passer is deterministic; ``seed`` is unused)."""
        self._others: deque[Sequence[float]] = deque(maxlen=self.velocity_window_steps + 1)
        self._prev_pose: Sequence[float] | None = None
        self._prev_action = STOP
        self._other_v = (0.0, 0.0)
        self._recover = 0
        self._recover_action = STOP
        self._backing = False
        self._pushing = False

    def act(self, truth: Mapping[str, Any]) -> int:
        """Return the next action; ``truth`` may carry ``touched`` (an env's ``info``).

        Call it at every control step: the receiver's velocity and the stuck test compare
        with the previous call. When another controller drives (a learner guided or
        labelled by the passer), tell it the applied action with :meth:`executed`.
        """
        action = self._act(truth)
        self._prev_action = action
        return action

    def executed(self, action: int) -> None:
        """Record the action actually applied after the last :meth:`act` call."""
        self._prev_action = action

    def _act(self, truth: Mapping[str, Any]) -> int:
        pose, ball, other = truth["pose"], truth["ball"], truth["other"]
        if other is None:
            return STOP
        self._others.append(other)
        if self.receiver_velocity and len(self._others) > 1:
            first = self._others[0]
            rate = self.control_hz / (len(self._others) - 1)
            self._other_v = ((other[0] - first[0]) * rate, (other[1] - first[1]) * rate)
        moved = self._prev_pose is None or tuple(pose) != tuple(self._prev_pose)
        self._prev_pose = pose
        v_prev = ACTION_TABLE[self._prev_action][0]
        if not moved and v_prev != 0 and self._recover == 0:
            self._recover = _STUCK_STEPS
            self._recover_action = BACKWARD if v_prev > 0 else FORWARD
        if self._recover > 0:
            self._recover -= 1
            return self._safe(self._recover_action, pose, other)
        if truth.get("touched", True) and self._will_hit(ball, other):
            return STOP
        return self._safe(self._approach(pose, ball, other), pose, other)

    def _approach(
        self, pose: Sequence[float], ball: Sequence[float], other: Sequence[float]
    ) -> int:
        rx, ry, h = pose
        d_ball = math.hypot(ball[0] - rx, ball[1] - ry)
        bx, by = _roll(ball, d_ball / self.speed_mps, self.decel_mps2)
        tx, ty = self._lead(bx, by, other)
        dist = math.hypot(tx - bx, ty - by) or 1e-9
        ex, ey = self._feasible(bx, by, (tx - bx) / dist, (ty - by) / dist)
        wx, wy = rx - bx, ry - by
        behind = -(wx * ex + wy * ey)  # > 0: the robot is on the far side from the target
        lateral = wx * -ey + wy * ex
        heading_err = _wrap(math.atan2(ey, ex) - h)
        c = self.contact_m
        lined = abs(heading_err) < _ALIGN_RAD and abs(lateral) < _PASS_ALIGN_M and behind > 0.6 * c
        if self._pushing:
            lined = lined or (
                abs(heading_err) < _KEEP_RAD and abs(lateral) < _KEEP_M and behind > 0.5 * c
            )
        self._pushing = lined
        bearing_ball = _wrap(math.atan2(ball[1] - ry, ball[0] - rx) - h)
        away = ((ball[0] - rx) * ball[2] + (ball[1] - ry) * ball[3]) / (d_ball or 1e-9)
        ahead = abs(bearing_ball) < math.pi / 2
        if not lined and ahead and away < _AWAY_MPS and d_ball < c + _BACKOFF_M:
            self._backing = True
        if self._backing:
            room = d_ball - c - 0.1
            # Room for an S-bend of the minimum turning radius (about 0.3 m) onto the line.
            done = abs(heading_err) < 0.7 * _ALIGN_RAD and room > 2.0 * math.sqrt(
                0.3 * abs(lateral)
            )
            if lined or not ahead or d_ball > c + _BACKOFF_MAX_M or done:
                self._backing = False
            else:
                return BACKWARD_RIGHT if heading_err > 0 else BACKWARD_LEFT
        if behind < 0.6 * c:
            return _go_round(pose, bx, by, ex, ey, lateral, c)
        if lined:
            return steer_to(pose, bx + dist * ex, by + dist * ey, tolerance_rad=_AIM_RAD)
        carrot = max(behind - _LOOKAHEAD_M, c + 1.5 * abs(lateral))
        return steer_to(pose, bx - carrot * ex, by - carrot * ey, tolerance_rad=0.05)

    def _lead(self, bx: float, by: float, other: Sequence[float]) -> tuple[float, float]:
        """Return where the receiver will be when a ball kicked from (bx, by) reaches it.

        The flight time is the kicked ball's rolling time to the receiver's predicted
        spot (capped at ``lead_cap_s``), so the estimate is iterated from where it is now.
        """
        tx, ty = other[0], other[1]
        for _ in range(_INTERCEPT_STEPS):
            d = math.hypot(tx - bx, ty - by)
            tau = min(_roll_time(_KICK_MPS, d, self.decel_mps2), self.lead_cap_s)
            tx, ty = self._predict(other, tau)
        return tx, ty

    def _predict(self, other: Sequence[float], t_s: float) -> tuple[float, float]:
        """Return where the receiver will be after ``t_s`` at its estimated velocity.

        With ``turn_margin_m`` its path runs to and fro between the two points of its line
        where it turns back (a triangle wave along it); otherwise straight on.
        """
        vx, vy = self._other_v
        speed = math.hypot(vx, vy)
        if self.turn_margin_m is None or speed < 1e-6:
            return other[0] + vx * t_s, other[1] + vy * t_s
        ux, uy = vx / speed, vy / speed
        ahead, behind = self._room(other, ux, uy), self._room(other, -ux, -uy)
        span = ahead + behind
        if span < 1e-6:
            return other[0], other[1]
        along = (behind + speed * t_s) % (2.0 * span)
        offset = (along if along <= span else 2.0 * span - along) - behind
        return other[0] + offset * ux, other[1] + offset * uy

    def _room(self, other: Sequence[float], ux: float, uy: float) -> float:
        """Return how far the receiver can go along (ux, uy) before it turns back."""
        assert self.field is not None and self.turn_margin_m is not None
        lo, hi = 0.0, 2.0 * (self.field.half_length_m + self.field.half_width_m)
        if not self.field.inside(other[0], other[1], self.turn_margin_m):
            return 0.0
        for _ in range(_ROOM_STEPS):
            mid = 0.5 * (lo + hi)
            inside = self.field.inside(other[0] + mid * ux, other[1] + mid * uy, self.turn_margin_m)
            lo, hi = (mid, hi) if inside else (lo, mid)
        return lo

    def _will_hit(self, ball: Sequence[float], other: Sequence[float]) -> bool:
        """Return whether the rolling ball will run into the receiver (moving on)."""
        bx, by, vx, vy = ball
        speed = math.hypot(vx, vy)
        if speed < 0.1:
            return False
        dx, dy = vx / speed, vy / speed
        reach = speed * speed / (2.0 * self.decel_mps2)
        along = (other[0] - bx) * dx + (other[1] - by) * dy
        if along <= 0:
            return False
        t_s = min(_roll_time(speed, min(along, reach), self.decel_mps2), self.lead_cap_s)
        ox, oy = self._predict(other, t_s)
        along = (ox - bx) * dx + (oy - by) * dy
        perp = abs(-(ox - bx) * dy + (oy - by) * dx)
        return perp < _HIT_M and 0 < along - 0.25 < reach

    def _feasible(self, bx: float, by: float, ex: float, ey: float) -> tuple[float, float]:
        """Turn the kicking line until the spot behind the ball lies inside the field."""
        f = self.field
        d = self.contact_m + 0.1
        if f is None or f.inside(bx - d * ex, by - d * ey, _STAGE_WALL_M):
            return ex, ey
        base = math.atan2(ey, ex)
        for k in range(1, 13):
            for sign in (1.0, -1.0):
                a = base + sign * k * 0.13
                cx, cy = math.cos(a), math.sin(a)
                if f.inside(bx - d * cx, by - d * cy, _STAGE_WALL_M) and f.inside(
                    bx + 0.3 * cx, by + 0.3 * cy, 0.1
                ):
                    return cx, cy
        return ex, ey

    def _safe(self, action: int, pose: Sequence[float], other: Sequence[float]) -> int:
        """Return ``action``, or stop where it would drive at the nearby receiver."""
        v = ACTION_TABLE[action][0]
        dx, dy = other[0] - pose[0], other[1] - pose[1]
        if v == 0 or dx * dx + dy * dy > _CLEAR_M * _CLEAR_M:
            return action
        bearing = _wrap(math.atan2(dy, dx) - pose[2])
        if (v > 0 and abs(bearing) < 1.2) or (v < 0 and abs(bearing) > math.pi - 1.2):
            return STOP
        return action


def _go_round(
    pose: Sequence[Any], bx: Any, by: Any, ex: Any, ey: Any, lateral: Any, c: float
) -> Any:
    """Steer round the ball on the robot's side, well clear, to get behind it.

    Floats give an int, arrays an array (as :func:`steer_to`).
    """
    side = 2.0 * (lateral >= 0) - 1.0
    ax = bx - (c + 0.15) * ex + side * -ey * (c + 0.1)
    ay = by - (c + 0.15) * ey + side * ex * (c + 0.1)
    return steer_to(pose, ax, ay)


def _shooter(config: SimConfig) -> Behavior:
    return Kicker("goal", **_ball_handling(config))


def _passer(config: SimConfig, *, receiver_velocity: bool = True) -> Behavior:
    return Passer(
        **_ball_handling(config),
        control_hz=config.physics.control_hz,
        field=Field(config.field),
        receiver_velocity=receiver_velocity,
        **_RECEIVER_MOTION.get(config.env.receiver_behavior, {}),
    )


#: Behaviour name -> factory taking the simulator config (for speeds and decelerations).
BEHAVIORS: Mapping[str, Callable[[SimConfig], Behavior]] = {
    "stationary": lambda config: Stationary(),
    "do_nothing": lambda config: Stationary(),
    "random_walk": lambda config: RandomHeld(hold_steps=(10, 40)),
    "patrol": lambda config: Patrol(),
    "crossing": lambda config: Crossing(Field(config.field), config.robot.max_speed_mps),
    "random_held": lambda config: RandomHeld(),
    "move_to_ball": lambda config: MoveToBall(),
    "shooter": _shooter,
    "passer": _passer,
    "passer_still": lambda config: _passer(config, receiver_velocity=False),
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


def play_episode(env: Any, behavior: Behavior, seed: int) -> tuple[float, dict[str, Any]]:
    """Run one episode of a Gymnasium env driven by ``behavior`` alone.

    Args:
        env: A ``cvarl/Shoot-v0`` or ``cvarl/Pass-v0`` env (wrapped or not).
        behavior: The behaviour that drives the learner's robot, acting on ``info``.
        seed: Seeds the start and the behaviour.

    Returns:
        The last step's reward and ``info`` (``info["event"]`` says how it ended).
    """
    _, info = env.reset(seed=seed)
    behavior.reset(seed)
    while True:
        _, reward, terminated, truncated, info = env.step(behavior.act(info))
        if terminated or truncated:
            return float(reward), info
