"""A privileged planning teacher: search over action sequences in a copy of the world.

:class:`PlanningPartner` plays either role of the fleet's game on true state. Every
``replan_steps`` frames it restores a scratch :class:`~cvarl.sim.world.World` to the live
world's state (:meth:`~cvarl.sim.world.World.snapshot`) once per candidate and rolls the
candidate out for ``horizon`` frames, the partner played by a copy of the partner's model
as it stands this frame, the referee's calls judged on the rollout. The candidates are:
its role's hand-coded controller, and each of the 7 actions held for each of ``holds``
frames and then the controller. The best-scoring candidate is played until the next plan
(a held action for its first frames, or the controller).

A rollout scores the referee's rewards for the planner's robot along it, the pair's goal
counted for the passer too (its pass is only worth the goal after it), an ``out`` as
``out_penalty``, and at the horizon a shaped value (:func:`shaped_value`): how near the
ball is to where the role wants it (the goal mouth; for a passer that has not passed yet,
the shooter) and how fast it rolls there. Earlier goals score a little more.

The partner's model is its hand-coded controller, kept in step with the partner by seeing
the same true state every frame: exact when the partner is that controller, a
prediction otherwise. The hand-coded controllers stay the simple references.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

from cvarl.shared.errors import ConfigError
from cvarl.sim.behaviors import Behavior, make_behavior, remembers
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_game import OTHER_ROLE, ROLES
from cvarl.sim.referee import Referee
from cvarl.sim.world import StepEvents, World

__all__ = ["PlannerConfig", "PlanningPartner", "shaped_value"]

_N_ACTIONS = 7


@dataclass(frozen=True)
class PlannerConfig:
    """How the planner searches.

    Attributes:
        horizon: Frames each candidate is rolled out.
        replan_steps: Frames between plans (the chosen candidate is played in between).
        holds: Frames each fixed action is held before the controller takes over.
        out_penalty: Score of a rollout that puts the ball out (it ends the trial).
        shaped_weight: Weight of the shaped value at the horizon (below every event's).
    """

    horizon: int = 180
    replan_steps: int = 10
    holds: tuple[int, ...] = (10, 25)
    out_penalty: float = -1.0
    shaped_weight: float = 0.5

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.replan_steps < 1:
            raise ConfigError(
                f"planner: horizon and replan_steps must be >= 1, got {self.horizon}, "
                f"{self.replan_steps}"
            )
        if any(h < self.replan_steps for h in self.holds):
            raise ConfigError(
                f"planner.holds {self.holds}: each must be >= replan_steps "
                f"({self.replan_steps}), so a plan's first frames are one held action"
            )


def shaped_value(world: World, robot: int, role: str, shooter: int, passed: bool) -> float:
    """Return how well a rollout left the game for the role, in 0..1.

    The ball's target is the goal mouth's centre (the shooter, and a passer that has
    passed) or the shooter (a passer that has not). The value weighs the ball's nearness
    to its target (``1 - distance / field length``) by 0.6, its speed towards it (over
    1 m/s, clipped to -1..1) by 0.2, and the planner's robot's nearness to the ball by 0.2:
    a robot left at the ball can still act on it.
    """
    bx, by, vx, vy = world.ball_state()
    if role == "passer" and not passed:
        tx, ty, _ = world.robot_pose(shooter)
    else:
        tx, ty = world.field.half_length_m, 0.0
    length = 2.0 * world.field.half_length_m
    dx, dy = tx - bx, ty - by
    dist = math.hypot(dx, dy)
    towards = (vx * dx + vy * dy) / dist if dist > 1e-9 else 0.0
    rx, ry, _ = world.robot_pose(robot)
    value = (
        0.6 * (1.0 - dist / length)
        + 0.2 * max(-1.0, min(1.0, towards))
        + 0.2 * (1.0 - math.hypot(rx - bx, ry - by) / length)
    )
    return max(0.0, min(1.0, value))


class PlanningPartner:
    """The planning teacher for one role (see the module docstring).

    Args:
        role: ``passer`` or ``shooter``.
        config: The simulator's settings (the scratch world's).
        planner: How it searches.
        trial_steps: The trial's length (the referee's timeout in rollouts).

    Raises:
        ConfigError: If ``role`` is unknown.
    """

    def __init__(
        self,
        role: str,
        config: SimConfig | None = None,
        planner: PlannerConfig | None = None,
        *,
        trial_steps: int = 450,
    ) -> None:
        if role not in ROLES:
            raise ConfigError(f"planner role: expected one of {ROLES}, got {role!r}")
        self.role = role
        self.config = config or SimConfig()
        self.planner = planner or PlannerConfig()
        self.trial_steps = trial_steps
        self._own = make_behavior(role, self.config)
        self._other = make_behavior(OTHER_ROLE[role], self.config)
        self._scratch = World(self.config, n_robots=2)
        self._candidates = [None] + [
            (action, hold) for hold in self.planner.holds for action in range(_N_ACTIONS)
        ]
        #: Plans made and frames rolled out since construction (the planner's cost).
        self.plans = 0
        self.rolled_frames = 0
        self._referee: Referee | None = None

    def reset(self, seed: int) -> None:
        """Start a trial: both controllers and the belief of the referee's state."""
        self._own.reset(seed)
        self._other.reset(seed)
        self._referee = None
        self._left = 0
        self._fixed: int | None = None
        self._last: tuple[int, int] | None = None

    def act(self, world: World, robot: int) -> int:
        """Return this frame's action: the plan's, replanned every ``replan_steps``."""
        other = 1 - robot
        passer, shooter = (robot, other) if self.role == "passer" else (other, robot)
        if self._referee is None:
            self._referee = Referee(passer, shooter, trial_steps=self.trial_steps)
        elif self._last is not None:  # the belief sees the step the world took
            self._judge_touches(self._referee, world, self._last)
        if self._left == 0:
            self._fixed = self._plan(world, robot, passer, shooter)
            self._left = self.planner.replan_steps
        self._left -= 1
        controller = self._own.act(world.truth(robot))
        action = controller if self._fixed is None else self._fixed
        self._own.executed(action)
        partner_action = self._other.act(world.truth(other))
        self._other.executed(partner_action)
        self._last = (action, partner_action)
        return action

    @staticmethod
    def _judge_touches(referee: Referee, world: World, commands: tuple[int, int]) -> None:
        """Move the belief by one step: the touches that make a pass are the world's now."""
        touches = world.touches()
        events = StepEvents(goal=False, ball_out=False, collisions=(), touches=touches, blocked=())
        referee.judge(world, events, world.ball_state(), dict(enumerate(commands)))

    def _plan(self, world: World, robot: int, passer: int, shooter: int) -> int | None:
        """Return the best candidate's fixed action, or ``None`` for the controller.

        The controllers and the belief are copied as they stand before this frame's
        action, so each rollout replays this frame too.
        """
        referee = self._referee
        if referee is None:
            raise RuntimeError("PlanningPartner: act() plans only after reset()")
        snapshot = world.snapshot()
        if self._scratch.space is None:
            self._scratch.reset(robots=list(snapshot.poses), ball=snapshot.ball)
        self.plans += 1
        best, best_score = None, -math.inf
        for candidate in self._candidates:
            self._scratch.restore(snapshot)
            score = self._rollout(
                candidate,
                robot,
                copy.deepcopy(self._own),
                copy.deepcopy(self._other),
                copy.deepcopy(referee),
                passer,
                shooter,
            )
            if score > best_score:
                best, best_score = candidate, score
        return None if best is None else best[0]

    def _rollout(
        self,
        candidate: tuple[int, int] | None,
        robot: int,
        own: Behavior,
        partner: Behavior,
        referee: Referee,
        passer: int,
        shooter: int,
    ) -> float:
        """Roll one candidate out in the scratch world; return its score."""
        world, other, horizon = self._scratch, 1 - robot, self.planner.horizon
        fixed, hold = candidate if candidate is not None else (None, 0)
        own_remembers = remembers(own)
        score = 0.0
        for t in range(horizon):
            if t < hold:
                action = fixed
                if own_remembers:
                    own.act(world.truth(robot))
            else:
                action = own.act(world.truth(robot))
            own.executed(action)
            partner_action = partner.act(world.truth(other))
            partner.executed(partner_action)
            commands = {robot: action, other: partner_action}
            ball_before = world.ball_state()
            events = world.step(commands)
            self.rolled_frames += 1
            for call in referee.judge(world, events, ball_before, commands):
                if call.event == "goal":
                    return score + 1.0 + 0.1 * (horizon - t) / horizon
                if call.event == "out":
                    return score + self.planner.out_penalty
                if call.ends_trial:
                    return score
                if call.robot == robot:
                    score += call.reward
        value = shaped_value(world, robot, self.role, shooter, referee.passed)
        return score + self.planner.shaped_weight * value
