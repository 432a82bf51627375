"""n-step returns over held decisions, checked by hand on a chain."""

from __future__ import annotations

import numpy as np
import pytest

from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.offboard.learning.nstep import NStepReturns, back_up
from cvarl.shared.errors import ConfigError

GAMMA = 0.9


def _decide(returns: NStepReturns, env: int, row: int, action: int):
    return returns.decide(np.array([env]), np.array([[row]]), np.array([action]))


def test_a_two_step_return_spans_two_held_decisions_and_the_end_backs_up_the_rest() -> None:
    # One env walks a chain: decision 0 in row 0 held 3 steps (rewards 1, 0, 0), decision 1
    # in row 1 held 1 step (reward 0), decision 2 in row 2 held 1 step (reward 5), terminal.
    returns = NStepReturns(2, gamma=GAMMA, n_envs=1, n_active=1)
    assert len(_decide(returns, 0, 0, 3)) == 0
    for r in (1.0, 0.0, 0.0):
        returns.reward(np.array([r]))
    assert len(_decide(returns, 0, 1, 4)) == 0  # one decision waits: not yet n old
    returns.reward(np.array([0.0]))
    t = _decide(returns, 0, 2, 5)
    # Decision 0, backed up from decision 2: 1 + 0.9 * 0 + 0.81 * 0 + 0.729 * 0, 4 steps.
    assert t.x.tolist() == [[0]] and t.a.tolist() == [3]
    assert t.r == pytest.approx([1.0]) and t.tau.tolist() == [4]
    assert t.x_next.tolist() == [[2]] and t.terminal.tolist() == [False]
    returns.reward(np.array([5.0]))
    end = returns.end(np.array([0]), np.array([True]), np.array([[9]]))
    # Decision 1: 0 + 0.9 * 5 over 2 steps; decision 2: 5 over 1 step; both terminal.
    assert end.x.tolist() == [[1], [2]] and end.a.tolist() == [4, 5]
    assert end.r == pytest.approx([4.5, 5.0]) and end.tau.tolist() == [2, 1]
    assert end.terminal.tolist() == [True, True]
    # Nothing waits after the end: the next episode's first decision returns nothing.
    assert len(_decide(returns, 0, 7, 0)) == 0


def test_a_one_step_return_is_the_smdp_transition_of_each_decision() -> None:
    returns = NStepReturns(1, gamma=GAMMA, n_envs=1, n_active=1)
    _decide(returns, 0, 0, 1)
    returns.reward(np.array([2.0]))
    returns.reward(np.array([1.0]))
    t = _decide(returns, 0, 1, 2)
    assert t.r == pytest.approx([2.0 + GAMMA * 1.0]) and t.tau.tolist() == [2]
    assert t.x.tolist() == [[0]] and t.x_next.tolist() == [[1]]


def test_a_timeout_bootstraps_from_the_last_frame_and_envs_keep_their_own_returns() -> None:
    returns = NStepReturns(3, gamma=GAMMA, n_envs=2, n_active=2)
    returns.decide(np.array([0, 1]), np.array([[0, 1], [2, 3]]), np.array([0, 6]))
    returns.reward(np.array([1.0, 10.0]))
    returns.decide(np.array([1]), np.array([[4, 5]]), np.array([2]))
    returns.reward(np.array([1.0, 10.0]))
    end = returns.end(np.array([1]), np.array([False]), np.array([[8, 9]]))
    assert end.x.tolist() == [[2, 3], [4, 5]]
    assert end.r == pytest.approx([10.0 + GAMMA * 10.0, 10.0])
    assert end.tau.tolist() == [2, 1]
    assert end.x_next.tolist() == [[8, 9], [8, 9]] and end.terminal.tolist() == [False, False]
    # Env 0 is untouched by env 1's end: its decision holds 1 + 0.9 * 1 over 2 steps.
    left = returns.end(np.array([0]), np.array([True]), np.array([[0, 0]]))
    assert left.r == pytest.approx([1.0 + GAMMA]) and left.tau.tolist() == [2]


def test_the_learner_takes_an_n_step_transition_as_its_target() -> None:
    # Q(row 2, .) = 2 everywhere; decision 0's 2-step target is 1 + 0.9^4 * 2.
    returns = NStepReturns(2, gamma=GAMMA, n_envs=1, n_active=1)
    W = np.zeros((3, 7))
    W[2] = 2.0
    q = BatchTileQ(W, alpha=1.0, gamma=GAMMA, rng=np.random.default_rng(0))
    _decide(returns, 0, 0, 3)
    for r in (1.0, 0.0, 0.0):
        returns.reward(np.array([r]))
    _decide(returns, 0, 1, 4)
    returns.reward(np.array([0.0]))
    back_up(q, _decide(returns, 0, 2, 5))
    assert W[0, 3] == pytest.approx(1.0 + GAMMA**4 * 2.0)


@pytest.mark.parametrize(
    ("n", "gamma", "n_envs"), [(0, 0.9, 1), (1, 1.5, 1), (1, 0.9, 0)], ids=["n", "gamma", "envs"]
)
def test_bad_settings_are_refused_with_what_was_expected(n: int, gamma: float, n_envs: int) -> None:
    with pytest.raises(ConfigError, match="expected n, n_envs, n_active >= 1"):
        NStepReturns(n, gamma=gamma, n_envs=n_envs, n_active=1)
