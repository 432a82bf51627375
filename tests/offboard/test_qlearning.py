import numpy as np
import pytest

from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ, Transition, learn_offline
from cvarl.shared.errors import ConfigError

GAMMA = 0.9


def _chain_step(state, action, rng):
    # A 3-state chain: action 0 moves right (reaching state 2 pays 1 and ends), action 1
    # stays; in state 1, action 0 slips back to state 0 with probability 0.2.
    if action == 1:
        return state, 0.0, False
    if state == 1 and rng.random() < 0.2:
        return 0, 0.0, False
    if state == 1:
        return 2, 1.0, True
    return state + 1, 0.0, False


def _optimal_q():
    # Bellman optimality solved by hand: V1 = 0.8 + 0.2 * 0.9 V0, V0 = 0.9 V1.
    v1 = 0.8 / (1 - 0.2 * GAMMA * GAMMA)
    v0 = GAMMA * v1
    return np.array([[GAMMA * v1, GAMMA * v0], [0.8 + 0.2 * GAMMA * v0, GAMMA * v1]])


def _x(state):
    return np.array([state])


def test_online_q_learning_converges_to_the_optimal_values():
    rng = np.random.default_rng(0)
    cfg = LearnerConfig(
        n_features=2, n_actions=2, gamma=GAMMA, alpha=1.0, alpha_decay=0.7, epsilon=1.0
    )
    agent = SparseQ(cfg, rng)
    for _ in range(3000):
        state, done = 0, False
        while not done:
            action, greedy = agent.choose(_x(state))
            nxt, reward, done = _chain_step(state, action, rng)
            agent.update(_x(state), action, reward, 1, None if done else _x(nxt), greedy=greedy)
            state = nxt
    np.testing.assert_allclose(agent.table([_x(0), _x(1)]), _optimal_q(), atol=0.02)


def _random_walks(rng, episodes=400):
    logged = []
    for _ in range(episodes):
        state, done = 0, False
        while not done:
            action = int(rng.integers(2))
            nxt, reward, done = _chain_step(state, action, rng)
            logged.append(Transition(_x(state), action, reward, 1, _x(nxt), done))
            state = nxt
    return logged


def test_offline_sweeps_over_logged_transitions_converge_too():
    rng = np.random.default_rng(1)
    logged = _random_walks(rng)
    cfg = LearnerConfig(n_features=2, n_actions=2, gamma=GAMMA, alpha=0.02)
    agent = SparseQ(cfg, rng)
    learn_offline(agent, logged, sweeps=60)
    np.testing.assert_allclose(agent.table([_x(0), _x(1)]), _optimal_q(), atol=0.03)


def test_action_gap_keeps_the_best_values_and_pushes_the_others_down():
    rng = np.random.default_rng(1)
    logged = _random_walks(rng)
    cfg = LearnerConfig(n_features=2, n_actions=2, gamma=GAMMA, alpha=0.02, action_gap=0.5)
    agent = SparseQ(cfg, rng)
    learn_offline(agent, logged, sweeps=60)
    q, optimal = agent.table([_x(0), _x(1)]), _optimal_q()
    # Moving right is best in both states: its value is V*, the other's falls below Q*.
    np.testing.assert_allclose(q[:, 0], optimal[:, 0], atol=0.03)
    assert np.all(q[:, 1] < optimal[:, 1] - 0.05)
    with pytest.raises(ConfigError, match="action_gap"):
        LearnerConfig(n_features=2, action_gap=1.0)


def test_held_action_discounts_by_its_duration():
    cfg = LearnerConfig(n_features=2, n_actions=1, gamma=0.5, alpha=1.0)
    agent = SparseQ(cfg, np.random.default_rng(0))
    agent.W[1, 0] = 8.0
    agent.update(_x(0), 0, 0.25, 3, _x(1), greedy=True)
    assert agent.values(_x(0))[0] == pytest.approx(0.25 + 0.5**3 * 8.0)


def test_traces_spread_the_td_error_and_an_exploratory_action_cuts_them():
    cfg = LearnerConfig(n_features=3, n_actions=1, gamma=1.0, alpha=1.0, trace_lambda=0.5)
    agent = SparseQ(cfg, np.random.default_rng(0))
    agent.update(_x(0), 0, 0.0, 1, _x(1), greedy=True)
    agent.update(_x(1), 0, 1.0, 1, None, greedy=True)
    assert agent.values(_x(1))[0] == pytest.approx(1.0)
    assert agent.values(_x(0))[0] == pytest.approx(0.5)
    agent.update(_x(2), 0, 0.0, 1, _x(0), greedy=False)
    agent.update(_x(0), 0, 0.0, 1, None, greedy=True)
    assert agent.values(_x(2))[0] == pytest.approx(0.5)  # no trace survived the cut


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"gamma": 1.5}, r"learner\.gamma: expected in \[0, 1\], got 1\.5"),
        ({"alpha": 0.0}, r"learner\.alpha: expected in \(0, 1\]"),
        ({"n_features": 0}, r"learner\.n_features / n_actions: expected >= 1"),
    ],
)
def test_bad_settings_are_rejected(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        LearnerConfig(**{"n_features": 4, **kwargs})


def test_one_backward_replay_carries_the_reward_to_the_first_decision():
    # A logged 5-decision episode x0 -> ... -> x4 -> end with reward 1 at the end.
    episode = [Transition(_x(i), 0, float(i == 4), 1, _x(min(i + 1, 4)), i == 4) for i in range(5)]
    cfg = LearnerConfig(n_features=5, n_actions=2, gamma=GAMMA, alpha=1.0)
    forward, backward = (
        SparseQ(cfg, np.random.default_rng(0)),
        SparseQ(cfg, np.random.default_rng(0)),
    )
    learn_offline(forward, episode, sweeps=1)
    learn_offline(backward, episode[::-1], sweeps=1)
    assert forward.values(_x(0))[0] == 0.0  # in time order the reward moved back one step
    assert forward.values(_x(3))[0] == 0.0
    np.testing.assert_allclose(
        [backward.values(_x(i))[0] for i in range(5)], [GAMMA ** (4 - i) for i in range(5)]
    )


def test_imitation_lifts_the_label_until_it_leads_by_the_margin():
    # Two tiles active, three actions: Q(x) = [0.6, 0.2, 0.5], the teacher says action 1.
    cfg = LearnerConfig(n_features=2, n_actions=3, alpha=0.5, imitation_margin=0.1, n_active=2)
    agent = SparseQ(cfg, np.random.default_rng(0))
    x = np.array([0, 1])
    agent.W[:] = np.array([[0.3, 0.1, 0.25], [0.3, 0.1, 0.25]])
    # Rival 0 leads the label by 0.4, plus the margin: violation 0.5, each moves 0.125.
    assert agent.imitate(x, 1) == pytest.approx(0.5)
    np.testing.assert_allclose(agent.values(x), [0.475, 0.325, 0.5])
    # Now action 2 is the strongest rival (0.5 + 0.1 - 0.325 = 0.275).
    assert agent.imitate(x, 1) == pytest.approx(0.275)
    for _ in range(200):
        agent.imitate(x, 1)
    q = agent.values(x)
    assert q[1] - max(q[0], q[2]) == pytest.approx(0.1, abs=1e-6)
    before = agent.W.copy()
    assert agent.imitate(x, 1) == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(agent.W, before, atol=1e-6)
    with pytest.raises(ConfigError, match="imitation_margin"):
        LearnerConfig(n_features=2, imitation_margin=-0.1)


def test_without_a_td_target_only_the_teachers_labels_move_the_weights():
    config = LearnerConfig(n_features=3, n_actions=2, alpha=0.5, imitation_margin=1.0, td=False)
    agent = SparseQ(config, np.random.default_rng(0))
    assert agent.update(_x(0), 0, 1.0, 1, _x(1), greedy=True) == 0.0
    assert not agent.W.any()  # a reward of 1 taught nothing
    # Q(0, 1) - Q(0, 0) + m = 1 violated: the label's value rises and the rival's falls by
    # alpha * violation / 2 = 0.25 each.
    assert agent.imitate(_x(0), 1) == 1.0
    assert agent.W[0].tolist() == [-0.25, 0.25]
