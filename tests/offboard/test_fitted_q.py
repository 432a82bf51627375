"""Fitted Q iteration over tile rows against values worked out by hand."""

import numpy as np
import pytest

from cvarl.offboard.learning.fitted_q import FittedTileQ
from cvarl.shared.errors import ConfigError

GAMMA = 0.9
RIGHT, STAY = 0, 1


def _chain() -> FittedTileQ:
    """States 0 -> 1 -> 2 -> goal (reward 1, terminal) by RIGHT; STAY stays, reward 0.

    One active row per state (tabular); every (state, action) seen once.
    """
    q = FittedTileQ(np.zeros((3, 2)), gamma=GAMMA, rng=np.random.default_rng(0))
    x = np.array([[0], [1], [2], [0], [1], [2]])
    a = np.array([RIGHT, RIGHT, RIGHT, STAY, STAY, STAY])
    r = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    x_next = np.array([[1], [2], [2], [0], [1], [2]])
    terminal = np.array([False, False, True, False, False, False])
    q.update(x, a, r, np.ones(6, dtype=np.int64), x_next, terminal)
    return q


def test_keeping_transitions_leaves_the_weights_alone_until_the_fit():
    q = _chain()
    assert q.transitions == 6 and not q.W.any()


def test_the_fit_of_a_chain_is_its_discounted_distance_to_the_goal():
    q = _chain()
    assert q.fit() <= q.tolerance
    # Q(s, RIGHT) = gamma^(2 - s); Q(s, STAY) = gamma * max_a Q(s, a) = gamma^(3 - s).
    expected = np.array([[GAMMA**2, GAMMA**3], [GAMMA, GAMMA**2], [1.0, GAMMA]])
    np.testing.assert_allclose(q.W, expected, rtol=1e-12)
    # From W = 0 each sweep settles one more cell: Q(2, RIGHT), then Q(1, RIGHT) and
    # Q(2, STAY), then Q(0, RIGHT) and Q(1, STAY), then Q(0, STAY); the fifth moves none.
    assert q.last_sweeps == 5


def test_a_hold_discounts_by_its_steps_and_a_timeout_bootstraps():
    q = FittedTileQ(np.zeros((2, 1)), gamma=GAMMA, rng=np.random.default_rng(0))
    # State 1 ends the task (reward 2); state 0 reaches it after an action held 3 steps
    # that earned 0.5 on the way (discounted within the hold); the timeout is not terminal.
    q.update(
        np.array([[1], [0]]),
        np.array([0, 0]),
        np.array([2.0, 0.5]),
        np.array([1, 3]),
        np.array([[1], [1]]),
        np.array([True, False]),
    )
    q.fit()
    np.testing.assert_allclose(q.W[:, 0], [0.5 + GAMMA**3 * 2.0, 2.0], atol=1e-9)


def test_with_two_tilings_q_is_the_mean_over_tilings_of_the_tile_means():
    q = FittedTileQ(np.zeros((3, 1)), gamma=GAMMA, rng=np.random.default_rng(0))
    # Terminal transitions (targets = rewards): A and B share tile 0 of tiling one; in
    # tiling two A is in tile 1 and B in tile 2.
    q.update(
        np.array([[0, 1], [0, 2]]),
        np.array([0, 0]),
        np.array([1.0, 3.0]),
        np.ones(2, dtype=np.int64),
        np.array([[0, 1], [0, 2]]),
        np.array([True, True]),
    )
    q.fit()
    # Tile means: tile 0 -> 2, tile 1 -> 1, tile 2 -> 3; each weight is its mean / 2.
    np.testing.assert_allclose(q.W[:, 0], [1.0, 0.5, 1.5])
    np.testing.assert_allclose(q.values(np.array([[0, 1], [0, 2]]))[:, 0], [1.5, 2.5])


def test_a_fit_warm_starts_and_grows_with_the_data():
    q = _chain()
    q.fit()
    before = q.W.copy()
    q.update(  # a second success from state 2: its tile mean stays 1
        np.array([[2]]),
        np.array([RIGHT]),
        np.array([1.0]),
        np.ones(1, dtype=np.int64),
        np.array([[2]]),
        np.array([True]),
    )
    q.fit()
    assert q.transitions == 7 and q.last_sweeps == 1
    np.testing.assert_allclose(q.W, before, atol=1e-3)


def test_an_empty_table_chooses_uniformly():
    q = FittedTileQ(np.zeros((1, 4)), gamma=GAMMA, rng=np.random.default_rng(0))
    chosen = q.choose(np.zeros((4000, 1), dtype=np.intp), epsilon=0.0)
    counts = np.bincount(chosen, minlength=4)
    assert counts.min() > 850  # 1000 each expected; 850 is 5 standard deviations below


@pytest.mark.parametrize(
    ("W", "gamma", "sweeps"),
    [(np.zeros((2, 2)), 1.0, 10), (np.zeros((2, 2)), 0.9, 0), (np.zeros((2, 4))[:, ::2], 0.9, 5)],
)
def test_bad_settings_are_refused(W, gamma, sweeps):
    with pytest.raises(ConfigError, match="FittedTileQ: expected"):
        FittedTileQ(W, gamma=gamma, rng=np.random.default_rng(0), sweeps=sweeps)
