"""n-step returns over held decisions, for N envs at once.

A learner that holds actions makes a decision, holds it for tau control steps, then
decides again. One-step (SMDP) Q-learning backs each decision up from the next one:
``r + gamma^tau max_a Q(x', a)``. The n-step return backs it up from the decision n
later (Sutton & Barto 2018, §7.5, over decisions instead of steps):

    G = sum of the discounted rewards from decision t to decision t+n,
        + gamma^(steps from t to t+n) max_a Q(x_{t+n}, a),

with no bootstrap when the episode terminates in between, and a bootstrap from the last
frame when it is cut by the timeout (not a terminal state of the task). The rewards
are those of whatever actions were taken, greedy or exploring: the traces are never cut
at an exploratory action, unlike Watkins's Q(lambda), whose traces a learner exploring
one decision in ten loses every few decisions. Peng's Q(lambda) makes the same trade
(Peng & Williams 1996): a little bias towards the behaviour policy's values for returns
that carry reward back n decisions at once.

:class:`NStepReturns` keeps, per env, the last n decisions still waiting for their
target, and hands each back as one SMDP transition ``(x, a, G_rewards, tau, x_next,
terminal)``, which :meth:`~cvarl.offboard.learning.learners.BatchTileQ.update` takes as it is
(``tests/offboard/test_nstep.py`` checks the returns on a chain by hand). With n = 1 the
transitions are the one-step learner's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.shared.errors import ConfigError

__all__ = ["NStepReturns", "Transitions", "back_up"]


@dataclass(frozen=True)
class Transitions:
    """SMDP transitions, one row each.

    Attributes:
        x: Rows where each action was chosen, shape (k, active).
        a: The actions, shape (k,).
        r: Rewards from the decision to ``x_next``, discounted to the decision.
        tau: Control steps from the decision to ``x_next``.
        x_next: Rows at the decision backed up from (not read where ``terminal``).
        terminal: The episode terminated in between (no bootstrap).
    """

    x: NDArray[np.intp]
    a: NDArray[np.int64]
    r: NDArray[np.float64]
    tau: NDArray[np.int64]
    x_next: NDArray[np.intp]
    terminal: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.a)


def back_up(q: BatchTileQ, t: Transitions) -> None:
    """Apply the transitions' Q-learning updates to ``q`` (nothing when there are none)."""
    if len(t):
        q.update(t.x, t.a, t.r, t.tau, t.x_next, t.terminal)


@njit(cache=True)
def _decide(
    index: NDArray[np.int64],
    x: NDArray[np.intp],
    a: NDArray[np.int64],
    xs: NDArray[np.intp],
    actions: NDArray[np.int64],
    g: NDArray[np.float64],
    tau: NDArray[np.int64],
    discount: NDArray[np.float64],
    waiting: NDArray[np.bool_],
    head: NDArray[np.int64],
    count: NDArray[np.int64],
) -> tuple[
    NDArray[np.intp], NDArray[np.int64], NDArray[np.float64], NDArray[np.int64], NDArray[np.intp]
]:
    """:meth:`NStepReturns.decide` on its slots: the oldest decisions out, the new ones in.

    Returns (x, a, G, tau, x_next) of the envs of ``index`` that had n decisions waiting,
    in the order of ``index``.
    """
    n = waiting.shape[1]
    full = 0
    for e in index:
        full += count[e] == n
    x_old = np.empty((full, x.shape[1]), dtype=np.intp)
    a_old = np.empty(full, dtype=np.int64)
    g_old = np.empty(full)
    tau_old = np.empty(full, dtype=np.int64)
    x_next = np.empty((full, x.shape[1]), dtype=np.intp)
    i = 0
    for j, e in enumerate(index):
        if count[e] == n:
            slot = head[e]
            x_old[i] = xs[e, slot]
            a_old[i] = actions[e, slot]
            g_old[i] = g[e, slot]
            tau_old[i] = tau[e, slot]
            x_next[i] = x[j]
            waiting[e, slot] = False
            head[e] = (slot + 1) % n
            count[e] -= 1
            i += 1
        new = (head[e] + count[e]) % n
        xs[e, new] = x[j]
        actions[e, new] = a[j]
        g[e, new] = 0.0
        tau[e, new] = 0
        discount[e, new] = 1.0
        waiting[e, new] = True
        count[e] += 1
    return x_old, a_old, g_old, tau_old, x_next


@njit(cache=True)
def _reward(
    rewards: NDArray[np.float64],
    gamma: float,
    g: NDArray[np.float64],
    tau: NDArray[np.int64],
    discount: NDArray[np.float64],
    waiting: NDArray[np.bool_],
) -> None:
    """:meth:`NStepReturns.reward` on its slots: a waiting decision's G, tau and discount move."""
    for e in range(waiting.shape[0]):
        for s in range(waiting.shape[1]):
            if waiting[e, s]:
                g[e, s] += discount[e, s] * rewards[e]
                tau[e, s] += 1
                discount[e, s] *= gamma
            else:
                g[e, s] += 0.0  # as np.where's 0.0 added: a -0.0 becomes 0.0


class NStepReturns:
    """Per env, the decisions waiting for their n-step target (see the module docstring).

    Args:
        n: Decisions a return spans (1: one-step SMDP Q-learning).
        gamma: Discount per control step.
        n_envs: N.
        n_active: Active rows per state.

    Raises:
        ConfigError: If ``n`` or ``n_envs`` is below 1 or ``gamma`` is outside [0, 1].
    """

    def __init__(self, n: int, *, gamma: float, n_envs: int, n_active: int) -> None:
        if n < 1 or n_envs < 1 or n_active < 1 or not 0.0 <= gamma <= 1.0:
            raise ConfigError(
                f"NStepReturns: expected n, n_envs, n_active >= 1 and gamma in [0, 1], got "
                f"{n}, {n_envs}, {n_active}, {gamma}"
            )
        self.n, self.gamma = n, gamma
        self._x = np.zeros((n_envs, n, n_active), dtype=np.intp)
        self._a = np.zeros((n_envs, n), dtype=np.int64)
        self._g = np.zeros((n_envs, n))
        self._tau = np.zeros((n_envs, n), dtype=np.int64)
        self._discount = np.ones((n_envs, n))
        self._waiting = np.zeros((n_envs, n), dtype=np.bool_)
        # Slot of each env's oldest waiting decision, and how many wait.
        self._head = np.zeros(n_envs, dtype=np.int64)
        self._count = np.zeros(n_envs, dtype=np.int64)

    def decide(
        self, index: NDArray[np.int64], x: NDArray[np.intp], a: NDArray[np.int64]
    ) -> Transitions:
        """Record the envs' new decisions; return the ones now n decisions old, backed up.

        Args:
            index: The deciding envs, distinct.
            x: Their rows, shape (k, active).
            a: Their actions.

        Returns:
            One transition per env of ``index`` that had n decisions waiting: its oldest,
            with ``x`` of this decision as ``x_next``.
        """
        x_old, a_old, g, tau, x_next = _decide(
            np.asarray(index, dtype=np.int64),
            x,
            np.asarray(a, dtype=np.int64),
            self._x,
            self._a,
            self._g,
            self._tau,
            self._discount,
            self._waiting,
            self._head,
            self._count,
        )
        return Transitions(x_old, a_old, g, tau, x_next, np.zeros(len(a_old), dtype=np.bool_))

    def reward(self, rewards: NDArray[np.float64]) -> None:
        """Add one control step's rewards (every env's) to every waiting decision."""
        _reward(
            np.asarray(rewards, dtype=np.float64),
            self.gamma,
            self._g,
            self._tau,
            self._discount,
            self._waiting,
        )

    def end(
        self, index: NDArray[np.int64], terminal: NDArray[np.bool_], x_last: NDArray[np.intp]
    ) -> Transitions:
        """End the envs' episodes: every waiting decision is backed up, and none waits on.

        Args:
            index: The envs whose episode ended, distinct.
            terminal: Per env of ``index``, whether it ended in a terminal state.
            x_last: Per env of ``index``, the rows of its last frame (the bootstrap of a
                timeout; not read where terminal), shape (k, active).

        Returns:
            The waiting decisions of those envs, oldest first within each env.
        """
        index = np.asarray(index, dtype=np.int64)
        order = (self._head[index, None] + np.arange(self.n)) % self.n
        waiting = self._waiting[index[:, None], order]
        rows, cols = np.nonzero(waiting)
        envs, slots = index[rows], order[rows, cols]
        done = self._backed_up(
            envs, slots, x_last[rows], np.asarray(terminal, dtype=np.bool_)[rows]
        )
        self._waiting[index] = False
        self._count[index] = 0
        self._head[index] = 0
        return done

    def _backed_up(
        self,
        envs: NDArray[np.int64],
        slots: NDArray[np.int64],
        x_next: NDArray[np.intp],
        terminal: NDArray[np.bool_],
    ) -> Transitions:
        """Return the waiting decisions at (envs, slots) as transitions to ``x_next``."""
        return Transitions(
            self._x[envs, slots],
            self._a[envs, slots],
            self._g[envs, slots],
            self._tau[envs, slots],
            x_next,
            terminal,
        )
