"""A Table 2 learner from reward alone, trained in the batched world.

:func:`batch_work` builds what :func:`~cvarl.offboard.learning.training.train` needs to
train a row's tile-coded or tabular Q from reward alone (no guided decisions, no lessons,
no teacher labels, no true state) in :mod:`cvarl.sim.batch_env`'s envs, ``job.batch_envs``
episodes at a time: the training
(:class:`~cvarl.offboard.learning.batch_training.BatchTraining`: n-step Q-learning over
held decisions, Learning from Easy Missions, Polyak averaging with ``job.average_rate``)
and the checkpoints' scoring in the batched world on the validation checkpoint starts.
With ``job.backup`` ``fitted`` the learner is fitted Q iteration instead
(:class:`~cvarl.offboard.learning.fitted_q.FittedTileQ`): the same episodes, each
checkpoint's weights refitted on every transition so far, and no averaging (a fit has no
steps to average). Then :mod:`~cvarl.offboard.experiments.table2_work` scores the kept
table in the pymunk world, with the row's single-env encoder and feature map (the same
weights, rows and hold rule), as it scores every row.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.experiments.protocol import CHECKPOINT_STARTS
from cvarl.offboard.learning.batch_encoders import BatchRepresentation, batch_representation
from cvarl.offboard.learning.batch_training import BatchTraining
from cvarl.offboard.learning.encoders import Encoder
from cvarl.offboard.learning.episodes import Curriculum, FeatureMap
from cvarl.offboard.learning.fitted_q import FittedTileQ
from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.offboard.learning.qlearning import SparseQ
from cvarl.offboard.learning.scoring import RepresentationPolicy, greedy_success
from cvarl.offboard.learning.tasks import SUCCESS_EVENTS, task_config
from cvarl.shared.policy import HoldConfig
from cvarl.sim.batch_env import BatchPassEnv, BatchShootEnv, BatchSoccerEnv

if TYPE_CHECKING:
    from cvarl.offboard.experiments.table2_work import Job

__all__ = ["BACKUPS", "BatchWork", "batch_work"]

#: How the learner backs its transitions up (``Job.backup``).
BACKUPS = ("online", "fitted")


@dataclass
class BatchWork:
    """A batched row's training and the scoring of its checkpoints.

    Attributes:
        training: The row's training episodes in the batched world.
        validate: Scores weights on the checkpoint starts in the batched world (the
            restart argument of :func:`~cvarl.offboard.learning.training.train` is unused:
            a Table 2 job is one learner).
    """

    training: BatchTraining
    validate: Callable[[int, NDArray[np.float64]], float]


def batch_work(
    job: Job,
    encoder: Encoder,
    features: FeatureMap,
    agent: SparseQ,
    hold: HoldConfig,
) -> BatchWork:
    """Build a Table 2 job's training from reward alone in the batched world.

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
    success = SUCCESS_EVENTS[job.task]
    training = BatchTraining(
        make_envs(job.batch_envs),
        make_rep(job.batch_envs),
        q,
        config=config,
        hold=hold,
        success=success,
        curriculum=Curriculum(enabled=job.lem),
        seed=job.streams.training.start,
        average_rate=0.0 if fitted else job.average_rate,
        n_step=job.n_step,
    )
    judge_rng = np.random.default_rng([job.seed, 2])
    starts = CHECKPOINT_STARTS[: job.validation_episodes]

    def validate(restart: int, weights: NDArray[np.float64]) -> float:
        policy = RepresentationPolicy(make_rep(len(starts)), weights, hold, len(starts), judge_rng)
        won = greedy_success(policy, make_envs(len(starts)), seed=starts.start, success=success)
        return float(np.mean(won))

    return BatchWork(training, validate)
