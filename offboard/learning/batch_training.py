"""The tile-coded learner's training episodes in the batched world, N at a time.

:class:`BatchTraining` runs what :func:`~cvarl.offboard.learning.episodes.run_episode`
runs for one episode (with ``learn=True``) in every env of a
:class:`~cvarl.sim.batch_fleet.BatchFleetEnv` at once, on the learner's own
:class:`~cvarl.offboard.learning.qlearning.SparseQ` table:

- the state is the robot's canonical states and visibility codes
  (:class:`~cvarl.sim.batch_canonical.BatchCanonicalState`, as the bundle's
  ``TilePolicy`` computes them), tile-coded with the learner's
  :class:`~cvarl.shared.tiles.TileCoder` (:meth:`~cvarl.shared.tiles.TileCoder.active_many`);
- an action is held while the key lasts, at most ``hold.cap_steps`` (the robot's rule,
  :class:`~cvarl.sim.batch_tiles.BatchHold`); a decision closes the one ``n_step``
  decisions before it (:class:`~cvarl.offboard.learning.nstep.NStepReturns`; n = 1: the
  last one, the SMDP update), and an episode's end closes every waiting one with no
  bootstrap when terminal, from the last frame when truncated;
- the teacher (the role's hand-coded controller on true state) sees every step of every
  env (a memoryless one, the shooter's kicker, only the decisions that need its label);
  with ``guide_rate`` a decision is its label, and with the learner's
  ``imitation_margin`` its label takes a large-margin step at every decision (with the
  learner's ``td`` off, that step is all it learns: behaviour cloning);
- Learning from Easy Missions, when on, moves every env's start difficulty.

The updates of one vector step are computed from the table before it
(:class:`~cvarl.offboard.learning.learners.BatchTileQ`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.learning.averaging import PolyakAverage
from cvarl.offboard.learning.episodes import Curriculum
from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.offboard.learning.nstep import NStepReturns, back_up
from cvarl.offboard.learning.qlearning import SparseQ
from cvarl.shared.bundle import Estimator
from cvarl.shared.policy import HoldConfig
from cvarl.shared.tiles import TileCoder, TileSpec
from cvarl.sim.batch_canonical import BatchCanonicalState
from cvarl.sim.batch_env import EVENTS
from cvarl.sim.batch_fleet import BatchFleetEnv
from cvarl.sim.batch_tiles import BatchHold
from cvarl.sim.behaviors import Behavior, remembers
from cvarl.sim.fleet_game import LEARNER_SUCCESS

__all__ = ["BatchTraining", "TrainingProgress"]


@dataclass
class TrainingProgress:
    """What a run of training did: episodes ended, successes among them, env steps.

    Attributes:
        episodes: Episodes that ended.
        successes: Those the learner's success event ended.
        steps: Environment steps taken (every env's, in the batched world).
    """

    episodes: int = 0
    successes: int = 0
    steps: int = 0


class BatchTraining:
    """Training episodes of a tile-coded learner in every env of a batch (module doc).

    Args:
        env: The batched fleet env, not yet reset.
        estimators: The robot's estimators, in state-layout order.
        dims: Leading canonical states per object (the tile spec's ``dims``).
        spec: The learner's tile coding.
        agent: The learner; its table ``W`` is learned in place.
        hold: Action holding.
        teachers: One hand-coded controller per env (the teacher); ``None``: no teacher.
        guide_rate: Share of decisions that are the teacher's label.
        curriculum: Learning from Easy Missions.
        seed: The first training start's trial seed.
        average_rate: Polyak averaging of the weights per ended episode
            (:class:`~cvarl.offboard.learning.averaging.PolyakAverage`); 0: off.
        n_step: Decisions a return spans (:class:`~cvarl.offboard.learning.nstep.NStepReturns`);
            1: the one-step SMDP update.
    """

    def __init__(
        self,
        env: BatchFleetEnv,
        estimators: Sequence[Estimator],
        dims: Sequence[int],
        spec: TileSpec,
        agent: SparseQ,
        *,
        hold: HoldConfig,
        teachers: Sequence[Behavior] | None,
        guide_rate: float,
        curriculum: Curriculum,
        seed: int,
        average_rate: float = 0.0,
        n_step: int = 1,
    ) -> None:
        n = env.num_envs
        cfg = agent.config
        self.env, self.agent, self.curriculum = env, agent, curriculum
        self.state = BatchCanonicalState(
            estimators, dims, width_px=env.config.camera.width_px, n_envs=n
        )
        self.coder = TileCoder(spec)
        self.q = BatchTileQ(
            agent.W,
            alpha=cfg.alpha,
            gamma=cfg.gamma,
            imitation_margin=cfg.imitation_margin,
            action_gap=cfg.action_gap,
            rng=agent.rng,
        )
        self.hold = BatchHold(hold, n)
        self.average = PolyakAverage(agent.W, average_rate) if average_rate > 0 else None
        if self.average is not None:
            self.q.on_move = self.average.moved_cells
        self.teachers = list(teachers) if teachers is not None else None
        self._teacher_remembers = self.teachers is not None and any(
            remembers(t) for t in self.teachers
        )
        self.guide_rate = guide_rate if teachers is not None else 0.0
        self._imitate = teachers is not None and cfg.imitation_margin > 0
        self._td = cfg.td
        self._success = EVENTS.index(LEARNER_SUCCESS[env.role])
        self.returns = NStepReturns(n_step, gamma=cfg.gamma, n_envs=n, n_active=spec.n_active)
        env.reset(seed=seed, options={"difficulty": curriculum.difficulty})
        self._restart_teachers(np.arange(n))

    def _restart_teachers(self, index: NDArray[np.int64]) -> None:
        if self.teachers is not None:
            for i in index:
                self.teachers[i].reset(int(self.env.seeds[i]))

    def _labels(self, index: NDArray[np.int64]) -> NDArray[np.int64]:
        """Return the teachers' actions at this frame for the envs ``index``.

        Teachers that remember all see the frame; memoryless ones are asked only where a
        decision needs the label.
        """
        asked = None if self._teacher_remembers else index
        truths = self.env.truths(asked)  # the single env's info, "touched" included
        which = range(self.env.num_envs) if asked is None else asked
        labels = np.array(
            [self.teachers[i].act(truth) for i, truth in zip(which, truths, strict=True)],
            dtype=np.int64,
        )
        return labels[index] if asked is None else labels

    def run(self, episodes: int) -> TrainingProgress:
        """Train until ``episodes`` more episodes have ended; return what they did."""
        env, q, hold = self.env, self.q, self.hold
        progress = TrainingProgress()
        epsilon = self.agent.config.epsilon
        while progress.episodes < episodes:
            ys = env.features()
            z, codes, key = self.state.observe(ys)
            index = np.flatnonzero(hold.deciding(key))
            labels = self._labels(index) if self.teachers is not None else None
            if len(index):
                x_now = self.coder.active_many(z[index], codes[index])
                if self._imitate:
                    q.imitate(x_now, labels)
                choice = q.choose(x_now, epsilon)
                if self.guide_rate:
                    guided = self.agent.rng.random(len(index)) < self.guide_rate
                    choice[guided] = labels[guided]
                if self._td:
                    back_up(self.q, self.returns.decide(index, x_now, choice))
                hold.decide(index, choice, key[index])
            actions = hold.step()
            if self._teacher_remembers:
                for teacher, action in zip(self.teachers, actions, strict=True):
                    teacher.executed(int(action))
            self.state.push(actions, ys)
            _, rewards, terminated, truncated, infos = env.step(actions)
            progress.steps += env.num_envs
            if self._td:
                self.returns.reward(rewards)
            done = terminated | truncated
            if done.any():
                self._end(np.flatnonzero(done), terminated, infos["event"], progress)
        return progress

    def _end(
        self,
        index: NDArray[np.int64],
        terminated: NDArray[np.bool_],
        events: NDArray[np.int64],
        progress: TrainingProgress,
    ) -> None:
        """Close the ended episodes' last decisions and start their envs' next ones."""
        if self._td:
            x_last = np.zeros((len(index), self.coder.n_active), dtype=np.intp)
            cut = ~terminated[index]
            if cut.any():  # a timeout is not a terminal state: bootstrap from where it is
                z, codes, _ = self.state.observe(self.env.final_features(), index=index[cut])
                x_last[cut] = self.coder.active_many(z, codes)
            back_up(self.q, self.returns.end(index, terminated[index], x_last))
        wins = events[index] == self._success
        progress.episodes += len(index)
        progress.successes += int(wins.sum())
        if self.average is not None:
            self.average.end_episode(len(index))
        if self.curriculum.record_many(wins):
            self.env.set_difficulty(self.curriculum.difficulty)
        self.state.reset(index)
        self.hold.reset(index)
        self._restart_teachers(index)

    @property
    def difficulty(self) -> float:
        """The curriculum's current start difficulty."""
        return self.curriculum.difficulty

    def weights(self) -> NDArray[np.float64]:
        """Return the policy's weights: the average when averaging, else the table (a copy)."""
        return self.agent.W.copy() if self.average is None else self.average.weights()
