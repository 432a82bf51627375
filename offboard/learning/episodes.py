"""Episodes of learning and evaluation in the simulator, with action holding and LEM.

Action holding (Asada et al. 1996): a chosen action is kept until the learner's discrete
state changes or ``hold_cap_steps`` control steps pass; the Q update then discounts by
the steps it was held (an SMDP step). Learning from Easy Missions (LEM, Asada et al.
1996): training starts near the goal (difficulty 0) and the difficulty rises by
``lem_step`` each time the success rate over the last ``lem_window`` episodes at the
current difficulty reaches ``lem_threshold``. Evaluation always runs the default starts
(difficulty 1) with a timeout counted as failure.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cvarl.offboard.learning.encoders import Encoder, Observation
from cvarl.offboard.learning.qlearning import SparseQ, Transition
from cvarl.offboard.learning.tasks import SUCCESS_EVENTS
from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import HoldConfig
from cvarl.sim.behaviors import STOP, Behavior

__all__ = ["Curriculum", "EpisodeOutcome", "FeatureMap", "Guide", "HoldConfig", "run_episode"]


class FeatureMap(Protocol):
    """Turns an observation into active feature indices (tabular or tiles)."""

    n_active: int

    def active(self, obs: Observation) -> np.ndarray:
        """Return the active feature indices."""


@dataclass(frozen=True)
class Guide:
    """Teacher-guided exploration: some training decisions are a teacher's, not the learner's.

    At each decision of a training episode, with probability ``rate`` the action is the
    teacher's (a hand-coded controller acting on true state) instead of the learner's
    epsilon-greedy one. Q-learning is off-policy, so it learns the greedy policy's values
    from these transitions as from any other; the teacher only changes which state-action
    pairs get tried. The learner never sees the true state: its input stays its own
    representation, and evaluation is the learner's greedy policy alone.

    Attributes:
        teacher: The controller whose actions guide exploration.
        rate: Probability that a decision is the teacher's.
    """

    teacher: Behavior
    rate: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.rate <= 1.0:
            raise ConfigError(f"guide.rate: expected in [0, 1], got {self.rate}")


@dataclass(frozen=True)
class EpisodeOutcome:
    """The result of one episode.

    Attributes:
        success: Whether the task's success event ended it.
        event: The event that ended it, ``None`` at a timeout.
        steps: Control steps.
        decisions: Decisions (an action chosen, then held).
        reward: Undiscounted reward.
        teacher_decisions: Decisions that were the teacher's (guided exploration, lessons).
    """

    success: bool
    event: str | None
    steps: int
    decisions: int
    reward: float
    teacher_decisions: int = 0


class Curriculum:
    """Learning from Easy Missions: the difficulty of the next training start.

    Args:
        enabled: Without LEM every start is the default (difficulty 1).
        step: Difficulty increase per promotion.
        threshold: Success rate over the window that earns a promotion.
        window: Episodes judged at the current difficulty.
    """

    def __init__(
        self, *, enabled: bool, step: float = 0.1, threshold: float = 0.6, window: int = 40
    ) -> None:
        self.enabled = enabled
        self.step = step
        self.threshold = threshold
        self.difficulty = 0.0 if enabled else 1.0
        self._recent: deque[bool] = deque(maxlen=window)

    def record(self, success: bool) -> None:
        """Record a training episode's outcome, promoting when the window is good enough."""
        if not self.enabled or self.difficulty >= 1.0:
            return
        self._recent.append(success)
        full = len(self._recent) == self._recent.maxlen
        if full and np.mean(self._recent) >= self.threshold:
            self.difficulty = min(1.0, round(self.difficulty + self.step, 6))
            self._recent.clear()

    def record_many(self, successes: Iterable[bool]) -> bool:
        """Record ended episodes in turn (a batch's); return whether the difficulty moved."""
        level = self.difficulty
        for success in successes:
            self.record(bool(success))
        return self.difficulty != level


def run_episode(
    env: Any,
    task: str,
    encoder: Encoder,
    features: FeatureMap,
    agent: SparseQ,
    *,
    seed: int,
    difficulty: float = 1.0,
    epsilon: float = 0.0,
    learn: bool = False,
    hold: HoldConfig | None = None,
    guide: Guide | None = None,
    log: list[Transition] | None = None,
) -> EpisodeOutcome:
    """Run one episode of ``task`` with the learner, learning or evaluating.

    Args:
        env: An unwrapped :class:`cvarl.sim.envs.SoccerEnv`.
        task: ``shoot`` or ``pass`` (which event counts as success).
        encoder: The state representation.
        features: Its feature map for the learner.
        agent: The Q-learner.
        seed: Seeds the start.
        difficulty: Start difficulty in [0, 1].
        epsilon: Exploration rate (0: greedy, ties broken at random).
        learn: Update the Q-function.
        hold: Action holding; ``None`` holds with the defaults.
        guide: Teacher-guided exploration (training only); ``None``: the learner explores
            alone. When learning, with the learner's ``imitation_margin`` > 0, the teacher's
            label at every decision also takes a step of :meth:`SparseQ.imitate`.
        log: When given, every decision's transition is appended to it (for replay).

    Returns:
        The episode's outcome.
    """
    hold = hold or HoldConfig()
    _, info = env.reset(seed=seed, options={"difficulty": difficulty})
    encoder.reset()
    agent.end_episode()
    # The teacher sees every step (a stateful one, like the passer, tracks the receiver
    # from step to step) and is told the action applied; its label is used only when a
    # decision falls to it.
    label = STOP
    if guide is not None:
        guide.teacher.reset(seed)
        label = guide.teacher.act(info)

    # With a margin, the teacher's label teaches every decision of a guided training
    # episode, the learner's own included (DAgger's labels, Ross et al. 2011).
    imitate = learn and guide is not None and agent.config.imitation_margin > 0

    taught = 0

    def decide(x: np.ndarray) -> tuple[int, bool]:
        nonlocal taught
        if imitate:
            agent.imitate(x, label)
        if guide is not None and agent.rng.random() < guide.rate:
            taught += 1
            return label, agent.is_greedy(x, label)
        return agent.choose(x, epsilon)

    ys = env.features()
    obs = encoder.observe(ys, info)
    x = features.active(obs)
    key = obs.key
    action, _ = decide(x)
    gamma = agent.config.gamma
    held, acc, discount, total, steps, decisions = 0, 0.0, 1.0, 0.0, 0, 1
    while True:
        if guide is not None:
            guide.teacher.executed(action)
        _, reward, terminated, truncated, info = env.step(action)
        encoder.push(action, ys)
        steps += 1
        held += 1
        acc += discount * reward
        discount *= gamma
        total += reward
        ys = env.features()
        if terminated or truncated:
            if learn or log is not None:
                # A timeout is not a terminal state of the task: bootstrap from where it is.
                now = None if terminated else features.active(encoder.observe(ys, info))
            if learn:
                agent.update(x, action, acc, held, now, greedy=True)
            if log is not None:
                log.append(Transition(x, action, acc, held, x if now is None else now, terminated))
            break
        if guide is not None:
            label = guide.teacher.act(info)
        obs = encoder.observe(ys, info)
        if hold.keeps(held, same_state=obs.key == key):
            continue
        x_next = features.active(obs)
        next_action, greedy = decide(x_next)
        if learn:
            agent.update(x, action, acc, held, x_next, greedy=greedy)
        if log is not None:
            log.append(Transition(x, action, acc, held, x_next, False))
        x, key, action = x_next, obs.key, next_action
        held, acc, discount = 0, 0.0, 1.0
        decisions += 1
    event = info.get("event")
    return EpisodeOutcome(
        success=event == SUCCESS_EVENTS[task],
        event=event,
        steps=steps,
        decisions=decisions,
        reward=total,
        teacher_decisions=taught,
    )
