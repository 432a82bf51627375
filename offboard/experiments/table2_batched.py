"""A Table 2 learner from reward alone, trained in the batched world.

:func:`train_in_batch` trains a row's tile-coded or tabular Q from reward alone
(no guided decisions, no lessons, no teacher labels, no true state) in
:mod:`cvarl.sim.batch_env`'s envs, ``job.batch_envs`` episodes at a time, by n-step
Q-learning over held decisions (:mod:`~cvarl.offboard.learning.nstep`) with Learning
from Easy Missions (the pymunk learner's
:class:`~cvarl.offboard.learning.episodes.Curriculum`). With ``job.average_rate`` the
checkpoints are of the Polyak average of the weights
(:class:`~cvarl.offboard.learning.averaging.PolyakAverage`, moved once per ended episode),
as in the pymunk loop. The checkpoints are scored in the batched world on the validation
checkpoint starts and the best is kept. With ``job.backup`` ``fitted`` the learner is
fitted Q iteration instead (:class:`~cvarl.offboard.learning.fitted_q.FittedTileQ`): the
same episodes, each checkpoint's weights refitted on every transition so far, and no
averaging (a fit has no steps to average). Then :mod:`~cvarl.offboard.experiments.table2_work`
scores that table in the pymunk world, with the row's single-env encoder and feature
map (the same weights, rows and hold rule), as it scores every row.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.experiments.protocol import CHECKPOINT_STARTS
from cvarl.offboard.learning.averaging import PolyakAverage
from cvarl.offboard.learning.batch_encoders import BatchRepresentation, batch_representation
from cvarl.offboard.learning.batch_episodes import BatchEpisodes
from cvarl.offboard.learning.encoders import Encoder
from cvarl.offboard.learning.episodes import Curriculum, FeatureMap
from cvarl.offboard.learning.fitted_q import FittedTileQ
from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.offboard.learning.nstep import NStepReturns
from cvarl.offboard.learning.qlearning import SparseQ
from cvarl.offboard.learning.scoring import RepresentationPolicy, greedy_success
from cvarl.offboard.learning.tasks import SUCCESS_EVENTS, task_config
from cvarl.shared.policy import HoldConfig
from cvarl.sim.batch_env import BatchPassEnv, BatchShootEnv, BatchSoccerEnv

if TYPE_CHECKING:
    from cvarl.offboard.experiments.table2_work import Job

__all__ = ["BACKUPS", "BatchTrained", "train_in_batch"]

#: How the learner backs its transitions up (``Job.backup``).
BACKUPS = ("online", "fitted")


@dataclass
class BatchTrained:
    """What batched training made and did.

    Attributes:
        weights: The kept checkpoint's Q-weights.
        episodes: Training episodes ended.
        chosen_episodes: Episodes at the kept checkpoint.
        steps: Control steps, summed over the envs.
        decisions: Decisions, summed over the envs.
        difficulty: The curriculum's difficulty at the end.
        curve: Per checkpoint: episodes, greedy success (batched world, checkpoint starts),
            difficulty and training seconds.
    """

    weights: NDArray[np.float64]
    episodes: int = 0
    chosen_episodes: int = 0
    steps: int = 0
    decisions: int = 0
    difficulty: float = 0.0
    curve: list[dict[str, float]] = field(default_factory=list)


def train_in_batch(
    job: Job,
    encoder: Encoder,
    features: FeatureMap,
    agent: SparseQ,
    hold: HoldConfig,
) -> BatchTrained:
    """Train a Table 2 job's learner from reward alone in the batched world.

    Args:
        job: A :class:`~cvarl.offboard.experiments.table2_work.Job` whose row explores
            alone (``guide_rate`` and ``demo_rate`` 0).
        encoder: The row's single-env encoder.
        features: Its feature map.
        agent: Its learner, fresh: its table is trained in place, with its random stream
            and settings (alpha, gamma, epsilon; ``trace_lambda`` is not read: the return
            spans ``job.n_step`` decisions instead).
        hold: The hold rule.

    Raises:
        ValueError: If the job takes anything from the teacher, or its backup is unknown.
    """
    if job.guide_rate or job.demo_rate:
        raise ValueError(
            f"row {job.row!r}: the batched world trains reward-only rows; got guide_rate "
            f"{job.guide_rate} and demo_rate {job.demo_rate} (use --world pymunk)"
        )
    if job.backup not in BACKUPS:
        raise ValueError(f"row {job.row!r}: backup {job.backup!r}, expected one of {BACKUPS}")
    sim = task_config(job.max_steps, job.receiver)
    env_class = BatchShootEnv if job.task == "shoot" else BatchPassEnv
    objects = job.models.objects
    width_px = sim.camera.width_px

    def make_envs(n: int) -> BatchSoccerEnv:
        return env_class(num_envs=n, config=sim, objects=objects)

    def make_rep(n: int) -> BatchRepresentation:
        return batch_representation(encoder, features, width_px=width_px, n_envs=n)

    config = agent.config
    fitted = job.backup == "fitted"
    q = (
        FittedTileQ(agent.W, gamma=config.gamma, rng=agent.rng)
        if fitted
        else BatchTileQ(agent.W, alpha=config.alpha, gamma=config.gamma, rng=agent.rng)
    )
    n = job.batch_envs
    envs = make_envs(n)
    curriculum = Curriculum(enabled=job.lem)
    envs.reset(seed=job.streams.training.start, options={"difficulty": curriculum.difficulty})
    returns = NStepReturns(job.n_step, gamma=config.gamma, n_envs=n, n_active=config.n_active)
    success = SUCCESS_EVENTS[job.task]
    play = BatchEpisodes(
        envs, make_rep(n), q, hold, epsilon=config.epsilon, success=success, returns=returns
    )
    average = PolyakAverage(q.W, job.average_rate) if job.average_rate > 0 and not fitted else None
    if average is not None:
        q.on_move = average.moved_cells

    def greedy_weights() -> NDArray[np.float64]:
        return q.W.copy() if average is None else average.weights()

    trained = BatchTrained(weights=q.W.copy())
    best = -1.0
    judge_rng = np.random.default_rng([job.seed, 2])
    started = time.perf_counter()

    def checkpoint() -> None:
        nonlocal best
        if isinstance(q, FittedTileQ):
            q.fit()
        weights = greedy_weights()
        starts = CHECKPOINT_STARTS[: job.curve_episodes]
        policy = RepresentationPolicy(make_rep(len(starts)), weights, hold, len(starts), judge_rng)
        won = greedy_success(policy, make_envs(len(starts)), seed=starts.start, success=success)
        rate = float(np.mean(won))
        trained.curve.append(
            {
                "episodes": trained.episodes,
                "success": rate,
                "difficulty": curriculum.difficulty,
                "train_s": time.perf_counter() - started,
            }
        )
        if rate >= best:
            best = rate
            trained.weights, trained.chosen_episodes = weights, trained.episodes

    marks = [k / job.curve_points for k in range(1, job.curve_points)]
    while (
        trained.episodes < job.train_episodes and time.perf_counter() - started < job.train_time_s
    ):
        _, won = play.step()
        if len(won):
            trained.episodes += len(won)
            if average is not None:
                average.end_episode(len(won))
            if curriculum.record_many(won):
                envs.set_difficulty(curriculum.difficulty)
        progress = max(
            trained.episodes / job.train_episodes,
            (time.perf_counter() - started) / job.train_time_s,
        )
        if len(trained.curve) < len(marks) and progress >= marks[len(trained.curve)]:
            checkpoint()
    checkpoint()
    trained.steps, trained.decisions = play.steps, play.decisions
    trained.difficulty = curriculum.difficulty
    return trained
