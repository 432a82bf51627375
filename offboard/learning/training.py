"""One training schedule for every learner: checkpoints, restarts and the best one kept.

:func:`train` drives any :class:`Training` (the batched world's
:class:`~cvarl.offboard.learning.batch_training.BatchTraining`, the pymunk world's
:class:`~cvarl.offboard.learning.pymunk_training.PymunkTraining`) the same way, for the
trainer, Table 2 and the fleet experiment alike:

- **checkpoints**: checkpoint k of K falls at k/K of the episode budget or of the time
  budget, whichever comes first; the last one is always taken when training ends. A
  checkpoint scores the policy's weights (the Polyak average where the training
  averages, a fitted learner's fit) with the caller's ``validate``, on validation starts;
- **restarts**: ``restarts`` learners, each built by ``start(restart)`` from its own seed
  and training starts, trained in turn on the whole budget each;
- **keep-best**: the checkpoint that validated best over every restart is kept (on ties
  the later checkpoint of a restart, the earlier restart); without ``keep_best``, the
  last checkpoint of the last restart.

Example:
    trained = train(start, validate, Schedule(episodes=1500, checkpoints=20))
    weights, score = trained.weights, trained.score
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.learning.batch_training import TrainingProgress
from cvarl.shared.errors import ConfigError

__all__ = ["Schedule", "Trained", "Training", "train"]


class Training(Protocol):
    """Training episodes in a simulator, run a share at a time between checkpoints."""

    @property
    def difficulty(self) -> float:
        """The curriculum's start difficulty."""

    def run(self, episodes: int) -> TrainingProgress:
        """Train until at least ``episodes`` more episodes have ended."""

    def weights(self) -> NDArray[np.float64]:
        """Return the weights of the policy to validate (a new array)."""


@dataclass(frozen=True, kw_only=True)
class Schedule:
    """How long to train and how often to look.

    Attributes:
        episodes: Training episodes per restart.
        checkpoints: Checkpoints per restart (the last at the end of training).
        restarts: Learners trained, each on the whole budget.
        time_s: Most training wall time per restart, in seconds.
        keep_best: Keep the checkpoint that validated best (else the last one).

    Raises:
        ConfigError: If a count is below 1 or the time budget is not positive.
    """

    episodes: int
    checkpoints: int
    restarts: int = 1
    time_s: float = math.inf
    keep_best: bool = True

    def __post_init__(self) -> None:
        counts = (self.episodes, self.checkpoints, self.restarts)
        if min(counts) < 1 or not self.time_s > 0:
            raise ConfigError(
                f"Schedule: expected episodes, checkpoints and restarts >= 1 and time_s > 0, "
                f"got {counts} and {self.time_s}"
            )


@dataclass
class Trained:
    """What :func:`train` kept and did.

    Attributes:
        weights: The kept checkpoint's weights.
        score: Its validation score.
        restart: The restart it came from.
        chosen_episodes: That restart's training episodes at the checkpoint.
        difficulty: That restart's curriculum difficulty at the end of its training.
        progress: Every restart's training, summed.
        train_s: Wall time of all restarts, checkpoints included.
        curve: One row per checkpoint: restart, episodes, train_success,
            validation_success, difficulty, train_s.
    """

    weights: NDArray[np.float64]
    score: float
    restart: int
    chosen_episodes: int
    difficulty: float
    progress: TrainingProgress = field(default_factory=TrainingProgress)
    train_s: float = 0.0
    curve: list[dict[str, Any]] = field(default_factory=list)


def _add(total: TrainingProgress, ran: TrainingProgress) -> None:
    total.episodes += ran.episodes
    total.successes += ran.successes
    total.steps += ran.steps
    total.decisions += ran.decisions


@dataclass
class _Restart:
    """One restart's training, its checkpoints and the one it would keep."""

    restart: int
    training: Training
    validate: Callable[[int, NDArray[np.float64]], float]
    schedule: Schedule
    run: TrainingProgress = field(default_factory=TrainingProgress)
    curve: list[dict[str, Any]] = field(default_factory=list)
    kept: Trained | None = None

    def __post_init__(self) -> None:
        self._started = time.perf_counter()

    def elapsed_s(self) -> float:
        return time.perf_counter() - self._started

    def checkpoint(self) -> None:
        weights = self.training.weights()
        score = self.validate(self.restart, weights)
        run = self.run
        self.curve.append(
            {
                "restart": self.restart,
                "episodes": run.episodes,
                "train_success": run.successes / max(run.episodes, 1),
                "validation_success": score,
                "difficulty": self.training.difficulty,
                "train_s": self.elapsed_s(),
            }
        )
        if self.kept is None or not self.schedule.keep_best or score >= self.kept.score:
            self.kept = Trained(weights, score, self.restart, run.episodes, 0.0)

    def train(self, planned: int, on_progress: Callable[[int, int], None] | None) -> Trained:
        """Train on the whole budget; return the checkpoint this restart keeps."""
        schedule, run = self.schedule, self.run
        per_share = math.ceil(schedule.episodes / schedule.checkpoints)
        # With a time budget, smaller shares let a checkpoint fall near its time mark.
        share = per_share if math.isinf(schedule.time_s) else max(1, per_share // 10)
        marks = [k / schedule.checkpoints for k in range(1, schedule.checkpoints)]
        while run.episodes < schedule.episodes and self.elapsed_s() < schedule.time_s:
            _add(run, self.training.run(min(share, schedule.episodes - run.episodes)))
            if on_progress is not None:
                on_progress(self.restart * schedule.episodes + run.episodes, planned)
            done = max(run.episodes / schedule.episodes, self.elapsed_s() / schedule.time_s)
            looking = len(self.curve) < len(marks) and done >= marks[len(self.curve)]
            if looking and run.episodes < schedule.episodes:
                self.checkpoint()
        self.checkpoint()  # the last one, always
        kept = self.kept
        if kept is None:  # unreachable: the last checkpoint always keeps one
            raise RuntimeError("train: a restart ended without a checkpoint")
        kept.difficulty = self.training.difficulty
        return kept


def train(
    start: Callable[[int], Training],
    validate: Callable[[int, NDArray[np.float64]], float],
    schedule: Schedule,
    *,
    on_progress: Callable[[int, int], None] | None = None,
) -> Trained:
    """Train by the schedule; return the checkpoint kept (module docstring).

    Args:
        start: Builds restart k's fresh training.
        validate: Scores restart k's weights on the validation starts.
        schedule: Budgets, checkpoints, restarts and keep-best.
        on_progress: Told (episodes done, episodes planned) over all restarts after
            every share of training.
    """
    started = time.perf_counter()
    total = TrainingProgress()
    curve: list[dict[str, Any]] = []
    kept: Trained | None = None
    planned = schedule.restarts * schedule.episodes
    for restart in range(schedule.restarts):
        one = _Restart(restart, start(restart), validate, schedule)
        candidate = one.train(planned, on_progress)
        if kept is None or not schedule.keep_best or candidate.score > kept.score:
            kept = candidate
        _add(total, one.run)
        curve.extend(one.curve)
    if kept is None:  # unreachable: Schedule has restarts >= 1
        raise RuntimeError("train: no restart ran")
    kept.progress, kept.curve = total, curve
    kept.train_s = time.perf_counter() - started
    return kept
