"""The batched learner makes the single-world learner's states and updates."""

import numpy as np
import pytest

from cvarl.offboard.cva import fit_cva
from cvarl.offboard.identification.export import estimator_from_model
from cvarl.offboard.learning.learners import BatchQ, move_cells
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import StatePipeline
from cvarl.sim.batch_check import explore
from cvarl.sim.batch_states import BatchStates, greedy_rows

N_ENVS, N_STEPS = 6, 300


@pytest.fixture(scope="module")
def stream():
    """Exploring streams of the batched Shoot task and estimators fitted on them."""
    u, y, episode = explore("batched", "shoot", N_ENVS, N_STEPS, seed=7)
    estimators = [
        estimator_from_model(fit_cva(u, y[name], l=2, n=2, episode=episode), object_name=name)
        for name in ("ball", "goal", "line")
    ]
    return u, y, episode, estimators


def test_batched_states_equal_the_robots_pipeline_step_by_step(stream):
    u, y, episode, estimators = stream
    batch = BatchStates(estimators, N_ENVS)
    pipelines = [StatePipeline(estimators) for _ in range(N_ENVS)]
    rows = lambda t: np.arange(N_ENVS) * N_STEPS + t  # noqa: E731  (row of env i at step t)
    index = {row: k for k, row in enumerate(ACTION_TABLE)}
    actions = np.array([index[(int(v), int(phi))] for v, phi in u])
    seen = set()
    for t in range(N_STEPS):
        r = rows(t)
        if t > 0:
            new = np.flatnonzero(episode[r] != episode[r - 1])
            batch.reset(new)
            for i in new:
                pipelines[i].reset()
        ys = {name: v[r] for name, v in y.items()}
        got = batch.state(ys)
        for i, p in enumerate(pipelines):
            expected = p.state({name: v[i] for name, v in ys.items()})
            assert got[i] == expected, (t, i)
            seen.add(int(expected))
            p.push(u[r[i]], {name: v[i] for name, v in ys.items()})
        batch.push(actions[r], ys)
    # Not visible, warming up and quantized states all occurred.
    assert len(seen) > 20


def random_transitions(rng, n, n_states):
    return (
        rng.integers(0, n_states, n),
        rng.integers(0, 7, n),
        rng.normal(0, 1, n),
        rng.integers(0, n_states, n),
        rng.random(n) < 0.2,
    )


def sparse_q(n_states, table):
    agent = SparseQ(
        LearnerConfig(n_features=n_states, alpha=0.3, gamma=0.9, epsilon=0.0),
        np.random.default_rng(0),
    )
    agent.W[:] = table
    return agent


def test_distinct_transitions_make_the_single_learners_updates_exactly():
    rng = np.random.default_rng(1)
    n_states = 500
    q = BatchQ(n_states, alpha=0.3, gamma=0.9, rng=rng)
    q.Q[:] = rng.normal(0, 1, q.Q.shape)
    # 40 transitions on distinct states whose successors are none of them.
    states = rng.permutation(n_states)[:80]
    s, s_next = states[:40], states[40:]
    a, r, done = rng.integers(0, 7, 40), rng.normal(0, 1, 40), rng.random(40) < 0.3
    single = sparse_q(n_states, q.Q)
    deltas = q.update(s, a, r, s_next, done)
    for i in range(40):
        x_next = None if done[i] else np.array([s_next[i]])
        delta = single.update(np.array([s[i]]), int(a[i]), float(r[i]), 1, x_next, greedy=True)
        assert deltas[i] == pytest.approx(delta, abs=1e-12)
    np.testing.assert_allclose(q.Q, single.W, atol=1e-12, rtol=0)


def test_a_batch_with_repeats_moves_each_cell_as_updates_in_a_row_to_their_mean_target():
    rng = np.random.default_rng(2)
    n_states = 5  # few states: repeats of (s, a) and s' = s within the batch
    q = BatchQ(n_states, alpha=0.3, gamma=0.9, rng=rng)
    q.Q[:] = rng.normal(0, 1, q.Q.shape)
    start = q.Q.copy()
    s, a, r, s_next, done = random_transitions(rng, 64, n_states)
    q.update(s, a, r, s_next, done)
    # Each transition's own update from the same table, as the single learner makes it.
    updates = {}
    for i in range(64):
        single = sparse_q(n_states, start)
        x_next = None if done[i] else np.array([s_next[i]])
        single.update(np.array([s[i]]), int(a[i]), float(r[i]), 1, x_next, greedy=True)
        updates.setdefault((s[i], a[i]), []).append(single.W[s[i], a[i]] - start[s[i], a[i]])
    assert max(len(v) for v in updates.values()) > 1
    # k updates in a row towards the mean target: a share 1 - (1 - alpha)^k of the way.
    expected = start.copy()
    for (si, ai), moves in updates.items():
        expected[si, ai] += (1 - 0.7 ** len(moves)) * np.mean(moves) / 0.3
    np.testing.assert_allclose(q.Q, expected, atol=1e-12, rtol=0)


@pytest.mark.parametrize("n", [1, 7, 64, 5000])
def test_moved_cells_are_the_unique_and_bincount_forms_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for n_cells in (3, 1 << 20):
        cells = rng.integers(0, n_cells, n)
        cells[: n // 3] = cells[0]  # a cell many changes fall on
        changes = rng.normal(0, 1, n)
        table, want = (rng.normal(0, 1, (n_cells, 1)) for _ in range(2))
        want[:] = table
        unique, which, counts = np.unique(cells, return_inverse=True, return_counts=True)
        moved = np.bincount(which, weights=changes) * ((1 - 0.7**counts) / (0.3 * counts))
        want.reshape(-1)[unique] += moved
        got_cells, got_moved = move_cells(table, cells, changes, 0.3)
        np.testing.assert_array_equal(got_cells, unique)
        assert got_moved.tobytes() == moved.tobytes()
        assert table.tobytes() == want.tobytes()


def test_the_greedy_choice_is_the_argmax_of_the_best_actions_draws():
    rng = np.random.default_rng(5)
    q = rng.integers(-1, 2, (2000, len(ACTION_TABLE))).astype(np.float64)
    q[rng.random(q.shape) < 0.01] = np.nan  # a NaN row chooses action 0, as numpy's form
    q[q == 0] = -0.0
    draws = np.random.default_rng(6).random(q.shape)
    want = np.argmax((q == q.max(axis=1, keepdims=True)) * draws, axis=1)
    np.testing.assert_array_equal(greedy_rows(q, np.random.default_rng(6)), want)


def test_a_thousand_envs_in_one_state_do_not_make_the_table_diverge():
    q = BatchQ(3, alpha=0.5, gamma=0.99, rng=np.random.default_rng(0))
    s = np.zeros(1000, dtype=np.int64)
    for _ in range(200):
        q.update(s, np.zeros(1000, dtype=np.int64), np.ones(1000), s, np.zeros(1000, bool))
    # Each batch jumps to its target 1 + 0.99 Q: after 200, 100 (1 - 0.99^200) = 86.6.
    assert q.Q[0, 0] == pytest.approx(100 * (1 - 0.99**200), rel=1e-6)
    assert np.isfinite(q.Q).all()


def test_epsilon_greedy_breaks_ties_uniformly_and_explores_at_the_rate_asked():
    rng = np.random.default_rng(3)
    q = BatchQ(2, rng=rng)
    q.Q[0] = [0, 1, 1, 0, 0, 0, 1]  # three tied best actions
    q.Q[1, 4] = 5.0
    greedy = q.greedy(np.zeros(30_000, dtype=np.int64))
    counts = np.bincount(greedy, minlength=7)
    assert set(np.flatnonzero(counts)) == {1, 2, 6}
    assert counts[[1, 2, 6]] == pytest.approx([10_000] * 3, rel=0.05)
    acts = q.act(np.ones(30_000, dtype=np.int64), epsilon=0.3)
    # Greedy 4 with 0.7 + 0.3 / 7; each other action 0.3 / 7.
    assert np.mean(acts == 4) == pytest.approx(0.7 + 0.3 / 7, abs=0.01)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: BatchQ(0, rng=np.random.default_rng()), "n_states"),
        (lambda: BatchQ(3, alpha=0.0, rng=np.random.default_rng()), "alpha"),
        (lambda: BatchStates([], 3), "at least one estimator"),
    ],
)
def test_bad_settings_are_refused(make, match):
    with pytest.raises(ConfigError, match=match):
        make()
