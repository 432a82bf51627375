"""Q-learning over sparse binary features: tabular (one active feature) or tile-coded.

The action value is linear in active features: Q(x, a) = sum_{i in x} W[i, a], where x is
a small array of feature indices. A tabular learner has one active feature per state (its
index), which makes the update exactly the paper's eq. 8 (Watkins & Dayan 1992):

    Q(x, u) <- (1 - alpha) Q(x, u) + alpha (r + gamma^tau max_u' Q(x', u'))

with tau the number of control steps the action was held (an SMDP step; tau = 1 without
holding). A tile-coded learner has one active feature per tiling and shares the step
alpha among them (Sutton & Barto 2018, §9.5). Watkins's Q(lambda) keeps eligibility
traces of the recent (x, a) pairs and cuts them after an exploratory action
(Sutton & Barto 2018, §12.10).

With ``action_gap`` = k > 0 the target is persistent advantage learning's (Bellemare et
al. 2016, "Increasing the action gap"): the Q-learning target less k times how far the
action falls below the best one, at x or (if that costs it less) at x'. The greedy
policy of the true Q is unchanged, but its values of worse actions are pushed down, so
a small error of the approximation no longer flips the greedy action between two
nearly equal ones (a robot dithering back and forth).

With ``imitation_margin`` = m > 0, :meth:`SparseQ.imitate` adds the large-margin loss of
deep Q-learning from demonstrations (Hester et al. 2018, "Deep Q-learning from
demonstrations") on a teacher's label a_E at x: max_a [Q(x, a) + m [a != a_E]] - Q(x, a_E).
It lifts the label's value and lowers its strongest rival until the label leads by m;
the TD update alone only learns the values of what was tried.

The same update runs online (in the simulator) and offline over logged transitions
``(x, a, r, tau, x', done)``, repeated for several sweeps (:func:`learn_offline`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import greedy_action

__all__ = ["LearnerConfig", "SparseQ", "Transition", "learn_offline"]

Features = NDArray[np.intp]


@dataclass(frozen=True, kw_only=True)
class LearnerConfig:
    """Settings of a Q-learner.

    Attributes:
        n_features: Size of the weight table (rows of W).
        n_actions: Number of discrete actions.
        gamma: Discount per control step.
        alpha: Step size (shared among the active features).
        alpha_decay: alpha_t = alpha / (1 + visits(x, a))**alpha_decay per (feature, action)
            visit count; 0 keeps alpha constant.
        trace_lambda: lambda of Watkins's Q(lambda); 0 is one-step Q-learning.
        epsilon: Exploration rate of epsilon-greedy action choice.
        initial_q: Initial value of every Q(x, a) (optimism drives exploration).
        action_gap: k of persistent advantage learning, in [0, 1); 0 is plain Q-learning.
        imitation_margin: m of the large-margin loss on a teacher's labels
            (:meth:`SparseQ.imitate`); 0 turns it off.
        n_active: Active features per state (1 tabular, the tiling count for tiles); the
            initial weights are initial_q / n_active.
        td: Learn from the TD target; ``False`` leaves only the teacher's labels
            (:meth:`SparseQ.imitate`): behaviour cloning.
    """

    n_features: int
    n_actions: int = 7
    gamma: float = 0.99
    alpha: float = 0.5
    alpha_decay: float = 0.0
    trace_lambda: float = 0.0
    epsilon: float = 0.1
    initial_q: float = 0.0
    action_gap: float = 0.0
    imitation_margin: float = 0.0
    n_active: int = 1
    td: bool = True

    def __post_init__(self) -> None:
        if self.n_features < 1 or self.n_actions < 1:
            raise ConfigError(
                f"learner.n_features / n_actions: expected >= 1, got {self.n_features}, "
                f"{self.n_actions}"
            )
        for key in ("gamma", "trace_lambda", "epsilon"):
            value = getattr(self, key)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"learner.{key}: expected in [0, 1], got {value}")
        if not 0.0 < self.alpha <= 1.0:
            raise ConfigError(f"learner.alpha: expected in (0, 1], got {self.alpha}")
        if not 0.0 <= self.action_gap < 1.0:
            raise ConfigError(f"learner.action_gap: expected in [0, 1), got {self.action_gap}")
        if self.imitation_margin < 0:
            raise ConfigError(
                f"learner.imitation_margin: expected >= 0, got {self.imitation_margin}"
            )
        if self.alpha_decay < 0:
            raise ConfigError(f"learner.alpha_decay: expected >= 0, got {self.alpha_decay}")


@dataclass(frozen=True)
class Transition:
    """One logged decision: features x, action a, discounted reward r over tau steps."""

    x: Features
    a: int
    r: float
    tau: int
    x_next: Features
    done: bool


class SparseQ:
    """A linear Q-function over sparse binary features, learned by (Watkins) Q-learning.

    Args:
        config: The learner's settings.
        rng: Random generator for exploration and tie-breaking.
    """

    def __init__(self, config: LearnerConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.W = np.full((config.n_features, config.n_actions), config.initial_q / config.n_active)
        self._visits = np.zeros((config.n_features, config.n_actions), dtype=np.int64)
        self._traces: deque[tuple[Features, int, float]] = deque()
        #: Told of every change of W as (rows, action, change), e.g. a PolyakAverage.
        self.on_move: Callable[[Features, int, NDArray[np.float64] | float], None] | None = None

    def _move(self, rows: Features, action: int, change: NDArray[np.float64] | float) -> None:
        self.W[rows, action] += change
        if self.on_move is not None:
            self.on_move(rows, action, change)

    def values(self, x: Features) -> NDArray[np.float64]:
        """Return Q(x, .) for every action, shape (n_actions,)."""
        return self.W[x].sum(axis=0)

    def greedy(self, x: Features) -> int:
        """Return argmax_a Q(x, a), ties broken uniformly at random."""
        return greedy_action(self.values(x), self.rng)

    def choose(self, x: Features, epsilon: float | None = None) -> tuple[int, bool]:
        """Return an epsilon-greedy action and whether it was greedy.

        Args:
            x: Active features.
            epsilon: Exploration rate; defaults to the config's.
        """
        eps = self.config.epsilon if epsilon is None else epsilon
        greedy = self.greedy(x)
        if eps > 0 and self.rng.random() < eps:
            action = int(self.rng.integers(self.config.n_actions))
            return action, self.is_greedy(x, action)
        return greedy, True

    def is_greedy(self, x: Features, action: int) -> bool:
        """Whether ``action`` is one of the (possibly tied) best actions at ``x``."""
        q = self.values(x)
        return bool(q[action] == q.max())

    def end_episode(self) -> None:
        """Drop the eligibility traces (the episode is over)."""
        self._traces.clear()

    def update(
        self, x: Features, a: int, r: float, tau: int, x_next: Features | None, *, greedy: bool
    ) -> float:
        """Apply one (SMDP) Q-learning update and return the TD error.

        Args:
            x: Features where the action was chosen.
            a: The action.
            r: Reward accumulated while it was held, discounted within the hold.
            tau: Control steps it was held (>= 1).
            x_next: Features at the next decision, or None if the episode terminated.
            greedy: Whether the *next* action is greedy; an exploratory one cuts the
                traces (Watkins's Q(lambda)).

        Returns:
            The TD error; 0 without a TD target (``td`` off), when nothing changes.
        """
        cfg = self.config
        if not cfg.td:
            return 0.0
        q = self.values(x)
        target = r
        if x_next is not None:
            q_next = self.values(x_next)
            v_next = float(q_next.max())
            target += cfg.gamma**tau * v_next
        if cfg.action_gap:
            gap = float(q.max() - q[a])
            if x_next is not None:
                gap = min(gap, v_next - float(q_next[a]))
            target -= cfg.action_gap * gap
        delta = target - float(q[a])
        self._traces.appendleft((x, a, 1.0))
        self._visits[x, a] += 1
        decay = (cfg.gamma * cfg.trace_lambda) ** tau
        kept: deque[tuple[Features, int, float]] = deque()
        for xi, ai, ei in self._traces:
            step = cfg.alpha / len(xi)
            if cfg.alpha_decay:
                step = step / (1.0 + self._visits[xi, ai]) ** cfg.alpha_decay
            self._move(xi, ai, step * ei * delta)
            if ei * decay > 0.01:
                kept.append((xi, ai, ei * decay))
        self._traces = kept if (x_next is not None and greedy) else deque()
        return delta

    def imitate(self, x: Features, label: int) -> float:
        """Take one step on the large-margin loss of a teacher's label; return the violation.

        The loss is the squared hinge of max_a [Q(x, a) + m [a != label]] - Q(x, label),
        with m the config's ``imitation_margin``. A step of alpha moves Q(x, label) up and
        the strongest rival's value down, each by alpha / 2 times the violation, so the
        step shrinks as the label's lead nears m. Nothing changes once it leads by m.

        Args:
            x: Active features where the teacher chose.
            label: The teacher's action.
        """
        q = self.values(x)
        rivals = q + self.config.imitation_margin
        rivals[label] = -np.inf
        rival = int(rivals.argmax())
        violation = float(rivals[rival] - q[label])
        if violation <= 0:
            return 0.0
        step = self.config.alpha * violation / (2 * len(x))
        self._move(x, label, step)
        self._move(x, rival, -step)
        return violation

    def table(self, rows: Sequence[Features]) -> NDArray[np.float64]:
        """Return Q(x, .) for each feature set in ``rows``, shape (len(rows), n_actions)."""
        return np.stack([self.values(x) for x in rows])


def learn_offline(agent: SparseQ, transitions: Iterable[Transition], *, sweeps: int) -> float:
    """Apply the Q-learning update over logged transitions, repeated for ``sweeps`` passes.

    Args:
        agent: The learner (its traces are not used: logged actions were not chosen by it).
        transitions: Logged decisions, in any order.
        sweeps: Number of passes (>= 1).

    Returns:
        The mean absolute TD error of the last sweep.
    """
    if sweeps < 1:
        raise ValueError(f"sweeps: expected >= 1, got {sweeps}")
    logged = list(transitions)
    mean_abs = 0.0
    for _ in range(sweeps):
        total = 0.0
        for tr in logged:
            total += abs(
                agent.update(tr.x, tr.a, tr.r, tr.tau, None if tr.done else tr.x_next, greedy=False)
            )
        mean_abs = total / max(len(logged), 1)
    return mean_abs
