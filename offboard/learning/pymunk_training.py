"""A learner's training episodes in the pymunk world, one at a time.

:class:`PymunkTraining` plays training episodes with
:func:`~cvarl.offboard.learning.episodes.run_episode` (``learn=True``) in one pymunk env,
start after start, for :func:`~cvarl.offboard.learning.training.train`: the pymunk form of
:class:`~cvarl.offboard.learning.batch_training.BatchTraining`, for the learners and
scenarios the batched world does not run. On top of the batched loop's guidance,
Learning from Easy Missions and Polyak averaging it gives lessons (Lin 1992): with
``lessons.rate`` a training episode is the teacher's from a default start, held like the
learner's actions, learnt from off-policy online and then by ``lessons.sweeps`` backward
replays of its transitions; lessons do not count towards the curriculum.

Example:
    training = PymunkTraining(env, "shoot", encoder, features, agent, hold=hold,
                              seeds=range(70_000_000, 71_000_000), curriculum=curriculum)
    progress = training.run(100)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.learning.averaging import PolyakAverage
from cvarl.offboard.learning.batch_training import TrainingProgress
from cvarl.offboard.learning.encoders import Encoder
from cvarl.offboard.learning.episodes import Curriculum, FeatureMap, Guide, HoldConfig, run_episode
from cvarl.offboard.learning.qlearning import SparseQ, Transition, learn_offline
from cvarl.shared.errors import ConfigError

__all__ = ["Lessons", "PymunkTraining"]


@dataclass(frozen=True)
class Lessons:
    """Whole teacher episodes among the training episodes.

    Attributes:
        guide: The teacher (its ``rate`` 1: it drives every decision of a lesson).
        rate: Share of training episodes that are lessons.
        sweeps: Backward replays of each lesson's transitions.
        rng: Draws which episodes are lessons.
    """

    guide: Guide
    rate: float
    sweeps: int
    rng: np.random.Generator

    def __post_init__(self) -> None:
        if not 0.0 < self.rate <= 1.0 or self.sweeps < 0:
            raise ConfigError(
                f"Lessons: expected rate in (0, 1] and sweeps >= 0, got {self.rate}, {self.sweeps}"
            )


class PymunkTraining:
    """Training episodes one at a time in a pymunk env (module docstring).

    Args:
        env: The unwrapped pymunk env.
        task: ``shoot`` or ``pass``.
        encoder: The learner's representation.
        features: Its feature map.
        agent: The learner, trained in place.
        hold: Action holding.
        seeds: Training starts, taken in order (one per episode, lessons included).
        curriculum: Learning from Easy Missions.
        guide: Teacher-guided exploration; ``None``: the learner explores alone.
        lessons: Whole teacher episodes; ``None``: none.
        average_rate: Polyak averaging of the weights per episode; 0: off.
    """

    def __init__(
        self,
        env: Any,
        task: str,
        encoder: Encoder,
        features: FeatureMap,
        agent: SparseQ,
        *,
        hold: HoldConfig,
        seeds: Sequence[int],
        curriculum: Curriculum,
        guide: Guide | None = None,
        lessons: Lessons | None = None,
        average_rate: float = 0.0,
    ) -> None:
        self.env, self.task, self.encoder, self.features = env, task, encoder, features
        self.agent, self.hold, self.seeds, self.curriculum = agent, hold, seeds, curriculum
        self.guide, self.lessons = guide, lessons
        self.average = PolyakAverage(agent.W, average_rate) if average_rate > 0 else None
        if self.average is not None:
            agent.on_move = self.average.moved
        self._episode = 0
        #: Lessons played so far.
        self.lessons_played = 0
        #: Decisions that were the teacher's so far (guidance and lessons).
        self.teacher_decisions = 0

    def run(self, episodes: int) -> TrainingProgress:
        """Train ``episodes`` more episodes."""
        progress = TrainingProgress()
        log: list[Transition] = []
        for _ in range(episodes):
            lessons = self.lessons
            is_lesson = lessons is not None and lessons.rng.random() < lessons.rate
            outcome = run_episode(
                self.env,
                self.task,
                self.encoder,
                self.features,
                self.agent,
                seed=self.seeds[self._episode],
                difficulty=1.0 if is_lesson else self.curriculum.difficulty,
                epsilon=self.agent.config.epsilon,
                learn=True,
                hold=self.hold,
                guide=lessons.guide if is_lesson and lessons else self.guide,
                log=log if is_lesson else None,
            )
            self._episode += 1
            if is_lesson and lessons is not None:
                if lessons.sweeps:
                    learn_offline(self.agent, log[::-1], sweeps=lessons.sweeps)
                log.clear()
                self.lessons_played += 1
            else:
                self.curriculum.record(outcome.success)
            if self.average is not None:
                self.average.end_episode()
            self.teacher_decisions += outcome.teacher_decisions
            progress.episodes += 1
            progress.steps += outcome.steps
            progress.decisions += outcome.decisions
            progress.successes += outcome.success
        return progress

    @property
    def difficulty(self) -> float:
        """The curriculum's start difficulty."""
        return self.curriculum.difficulty

    def weights(self) -> NDArray[np.float64]:
        """Return the policy's weights: the average when averaging, else the table (a copy)."""
        agent = self.agent
        return agent.W.copy() if self.average is None else self.average.weights()
