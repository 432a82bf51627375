"""The fleet's referee: turns each simulated step into the robots' events and rewards.

The task is the paper's two-robot one (Uchibe et al. 1998, §5): the *passer* kicks the
ball to the *shooter*, who shoots it into the goal. Per step (:meth:`Referee.judge`):

| what happened                               | passer          | shooter      | ends |
|---------------------------------------------|-----------------|--------------|------|
| the ball went into the goal                 | goal, 0         | goal, 1      | yes  |
| the ball hit a wall outside the mouth       | out, 0          | out, 0       | yes  |
| the passer's ball rolled into the shooter   | pass, 1         | pass_received, 0 | no |
| a driving robot ran into the other          | collision, -0.8 | (if driving) | no   |
| ``trial_steps`` steps passed                | timeout, 0      | timeout, 0   | yes  |

A pass counts once per trial and only if the ball, before the contact, rolled at the
shooter at ``pass_speed_mps`` or faster (a shooter driving into a still ball is no pass),
as in ``cvarl/Pass-v0``. A collision is reported on its first step only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from cvarl.shared.actions import ACTION_TABLE
from cvarl.sim.world import BallState, StepEvents, World

__all__ = ["OUTCOMES", "Call", "Referee", "outcome_calls"]

#: Slowest ball that still makes a pass.
PASS_SPEED_MPS = 0.05
COLLISION_REWARD = -0.8
_STOP = ACTION_TABLE.index((0, 0))


@dataclass(frozen=True)
class Call:
    """One event for one robot (world index) and whether the trial ends with it."""

    robot: int
    event: str
    reward: float
    ends_trial: bool


#: Per outcome of a trial: whether it ends the trial, and per role (``pass``, ``shoot``) the
#: event and reward its robot gets; the rows of the table above but the collision's.
OUTCOMES: dict[str, tuple[bool, dict[str, tuple[str, float]]]] = {
    "goal": (True, {"pass": ("goal", 0.0), "shoot": ("goal", 1.0)}),
    "out": (True, {"pass": ("out", 0.0), "shoot": ("out", 0.0)}),
    "pass": (False, {"pass": ("pass", 1.0), "shoot": ("pass_received", 0.0)}),
    "timeout": (True, {"pass": ("timeout", 0.0), "shoot": ("timeout", 0.0)}),
}


def outcome_calls(outcome: str, roles: Mapping[int, str]) -> list[Call]:
    """Return the calls of one outcome for every robot with a role, in ``roles``' order.

    Args:
        outcome: A key of :data:`OUTCOMES`.
        roles: Robot index -> its role, ``pass`` or ``shoot``.

    Raises:
        KeyError: If the outcome or a role is unknown.
    """
    ends, table = OUTCOMES[outcome]
    return [Call(robot, *table[role], ends) for robot, role in roles.items()]


class Referee:
    """Judges the two-robot task.

    Args:
        passer: World index of the passer.
        shooter: World index of the shooter.
        trial_steps: Steps after which a trial times out.
    """

    def __init__(self, passer: int, shooter: int, *, trial_steps: int) -> None:
        self.passer = passer
        self.shooter = shooter
        self._roles = {passer: "pass", shooter: "shoot"}
        self.trial_steps = trial_steps
        self.reset()

    def reset(self) -> None:
        """Start a trial: no touch, no pass, no collision yet."""
        self.passer_touched = False
        self.passed = False
        self._colliding = False
        self.steps = 0

    def _rolling_at_shooter(self, world: World, ball_before: BallState) -> bool:
        bx, by, vx, vy = ball_before
        sx, sy, _ = world.robot_pose(self.shooter)
        dx, dy = sx - bx, sy - by
        return vx * dx + vy * dy >= PASS_SPEED_MPS * math.hypot(dx, dy)

    def judge(
        self,
        world: World,
        events: StepEvents,
        ball_before: BallState,
        commands: dict[int, int],
    ) -> list[Call]:
        """Return the calls of one step.

        Args:
            world: The world after the step.
            events: The step's events.
            ball_before: The ball's state before the step.
            commands: The action each robot applied in the step.
        """
        self.steps += 1
        both = (self.passer, self.shooter)
        if events.goal:
            return outcome_calls("goal", self._roles)
        if events.ball_out:
            return outcome_calls("out", self._roles)
        calls = []
        if self.passer in events.touches:
            self.passer_touched = True
        if (
            self.passer_touched
            and not self.passed
            and self.shooter in events.touches
            and self._rolling_at_shooter(world, ball_before)
        ):
            self.passed = True
            calls += outcome_calls("pass", self._roles)
        colliding = any(set(pair) == set(both) for pair in events.collisions)
        if colliding and not self._colliding:
            calls += [
                Call(r, "collision", COLLISION_REWARD, False)
                for r in both
                if ACTION_TABLE[commands.get(r, _STOP)][0] != 0
            ]
        self._colliding = colliding
        if self.steps >= self.trial_steps:
            calls += outcome_calls("timeout", self._roles)
        return calls
