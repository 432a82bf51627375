"""The lazy Polyak average equals the dense one, episode by episode."""

import numpy as np
import pytest

from cvarl.offboard.learning.averaging import PolyakAverage
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ


def _random_episode(agent, rng, n_features):
    for _ in range(int(rng.integers(1, 20))):
        x = rng.integers(n_features, size=4)
        x_next = rng.integers(n_features, size=4)
        agent.update(x, int(rng.integers(7)), float(rng.normal()), 2, x_next, greedy=True)
        agent.imitate(x, int(rng.integers(7)))
    agent.end_episode()


@pytest.mark.parametrize("rate", [0.01, 0.5, 1.0])
def test_the_lazy_average_equals_the_dense_one(rate):
    n_features = 50
    config = LearnerConfig(n_features=n_features, n_active=4, alpha=0.3, imitation_margin=0.5)
    agent = SparseQ(config, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    lazy = PolyakAverage(agent.W, rate)
    agent.on_move = lazy.moved
    dense = agent.W.copy()
    for _ in range(300):
        _random_episode(agent, rng, n_features)
        lazy.end_episode()
        dense += rate * (agent.W - dense)
        np.testing.assert_allclose(lazy.weights(), dense, rtol=1e-9, atol=1e-12)
    assert not np.allclose(dense, agent.W) or rate == 1.0  # the average does lag the weights


def test_a_long_run_rescales_without_losing_the_average():
    agent = SparseQ(LearnerConfig(n_features=10, n_active=1), np.random.default_rng(0))
    lazy = PolyakAverage(agent.W, 0.9)
    agent.on_move = lazy.moved
    dense = agent.W.copy()
    rng = np.random.default_rng(2)
    for _ in range(400):  # 0.1 ** 400 is far below the rescale threshold
        _random_episode(agent, rng, 10)
        lazy.end_episode()
        dense += 0.9 * (agent.W - dense)
    np.testing.assert_allclose(lazy.weights(), dense, rtol=1e-9, atol=1e-12)


def test_a_rate_outside_the_unit_interval_is_refused():
    with pytest.raises(ValueError, match="rate"):
        PolyakAverage(np.zeros((2, 2)), 0.0)
