"""Episodes of a tile-coded or tabular learner from reward alone, N at a time.

:class:`BatchEpisodes` plays what :func:`~cvarl.offboard.learning.episodes.run_episode`
plays for a learner that explores alone (no teacher, no true state), in every env of a
batched env (:class:`~cvarl.sim.batch_env.BatchSoccerEnv`) at once:

- the state is the representation's
  (:func:`~cvarl.offboard.learning.batch_encoders.batch_representation`);
- an action is held while the key lasts, at most ``hold.cap_steps``
  (:class:`~cvarl.sim.batch_tiles.BatchHold`, the rule of ``run_episode`` and the robot);
- epsilon-greedy decisions, ties broken at random;
- learning, when given :class:`~cvarl.offboard.learning.nstep.NStepReturns`, is n-step
  Q-learning over decisions, every batch of updates computed from the table before it
  (:class:`~cvarl.offboard.learning.learners.BatchTileQ`). An episode's end backs its waiting
  decisions up with no bootstrap when terminal and from its last frame at a timeout.

Nothing here reads the world's truth: the envs' observations and rewards are all it gets.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.learning.batch_encoders import BatchRepresentation
from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.offboard.learning.nstep import NStepReturns, back_up
from cvarl.shared.policy import HoldConfig
from cvarl.sim.batch_env import EVENTS, BatchSoccerEnv
from cvarl.sim.batch_tiles import BatchHold

__all__ = ["BatchEpisodes"]


class BatchEpisodes:
    """Every env's episodes, one control step of all of them per :meth:`step`.

    Args:
        envs: The batched env, reset.
        rep: Its representation, for the same number of envs.
        q: The learner (its table, step size, discount and random draws).
        hold: The hold rule.
        epsilon: Exploration rate.
        success: The event that is success (an :data:`~cvarl.sim.batch_env.EVENTS` name).
        returns: Learn by n-step returns; ``None`` only plays.

    Attributes:
        steps: Control steps taken, summed over the envs.
        decisions: Decisions taken, summed over the envs.
    """

    def __init__(
        self,
        envs: BatchSoccerEnv,
        rep: BatchRepresentation,
        q: BatchTileQ,
        hold: HoldConfig,
        *,
        epsilon: float,
        success: str,
        returns: NStepReturns | None = None,
    ) -> None:
        self.envs, self.rep, self.q, self.epsilon, self.returns = envs, rep, q, epsilon, returns
        self.hold = BatchHold(hold, envs.num_envs)
        self._success = EVENTS.index(success)
        everyone = np.arange(envs.num_envs)
        rep.reset(everyone)
        self.hold.reset(everyone)
        self._ys = envs.features()
        self.steps = self.decisions = 0

    def step(self) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Step every env once; return the envs whose episode ended and which succeeded."""
        z, codes, key = self.rep.observe(self._ys)
        deciding = np.flatnonzero(self.hold.deciding(key))
        if len(deciding):
            x = self.rep.rows(z[deciding], codes[deciding], key[deciding])
            actions = self.q.choose(x, self.epsilon)
            if self.returns is not None:
                back_up(self.q, self.returns.decide(deciding, x, actions))
            self.hold.decide(deciding, actions, key[deciding])
            self.decisions += len(deciding)
        actions = self.hold.step()
        self.rep.push(actions, self._ys)
        _, rewards, terminated, truncated, infos = self.envs.step(actions)
        self.steps += self.envs.num_envs
        ended = np.flatnonzero(terminated | truncated)
        if self.returns is not None:
            self.returns.reward(rewards)
            if len(ended):
                z, codes, key = self.rep.observe(self.envs.final_features(), ended)
                x_last = self.rep.rows(z, codes, key)
                back_up(self.q, self.returns.end(ended, terminated[ended], x_last))
        if len(ended):
            self.rep.reset(ended)
            self.hold.reset(ended)
        self._ys = self.envs.features()
        return ended, infos["event"][ended] == self._success
