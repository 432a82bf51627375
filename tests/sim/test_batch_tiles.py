"""The batched tile learner computes what the robot's tile policy and SparseQ compute."""

import numpy as np
import pytest

from cvarl.offboard.cva import fit_cva
from cvarl.offboard.identification.export import estimator_from_model
from cvarl.offboard.learning.averaging import PolyakAverage
from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import ModelBundle
from cvarl.shared.canonical_state import VISIBLE, CanonicalState
from cvarl.shared.errors import ConfigError
from cvarl.shared.policies import TilePolicy
from cvarl.shared.tiles import TileCoder, TileSpec
from cvarl.sim.batch_canonical import BatchCanonicalState
from cvarl.sim.batch_check import explore
from cvarl.sim.batch_tiles import BatchTilePolicy, tile_rows, tile_values

N_ENVS, N_STEPS, WIDTH_PX = 6, 300, 320
DIMS = (2, 1, 2)


@pytest.fixture(scope="module")
def stream():
    """Exploring streams of the batched Shoot task, estimators at l = 1 and l = 2."""
    u, y, episode = explore("batched", "shoot", N_ENVS, N_STEPS, seed=11)
    estimators = [
        estimator_from_model(fit_cva(u, y[name], l=l, n=2, episode=episode), object_name=name)
        for name, l in (("ball", 2), ("goal", 1), ("line", 2))
    ]
    index = {row: k for k, row in enumerate(ACTION_TABLE)}
    actions = np.array([index[(int(v), int(phi))] for v, phi in u])
    return actions, y, episode, estimators


def frames(stream):
    """Yield (t, rows of step t, envs whose episode starts at t, features by object)."""
    _, y, episode, _ = stream
    for t in range(N_STEPS):
        r = np.arange(N_ENVS) * N_STEPS + t
        new = np.arange(N_ENVS) if t == 0 else np.flatnonzero(episode[r] != episode[r - 1])
        yield t, r, new, {name: v[r] for name, v in y.items()}


def test_batched_canonical_states_equal_the_robots_frame_by_frame(stream):
    actions, _, _, estimators = stream
    batch = BatchCanonicalState(estimators, DIMS, width_px=WIDTH_PX, n_envs=N_ENVS)
    single = [
        CanonicalState(estimators, width_px=WIDTH_PX, leading=DIMS, current_frame=True)
        for _ in range(N_ENVS)
    ]
    codes_seen = set()
    for _, r, new, ys in frames(stream):
        batch.reset(new)
        for i in new:
            single[i].reset()
        z, codes, keys = batch.observe(ys)
        for i, state in enumerate(single):
            frame = {name: v[i] for name, v in ys.items()}
            key, expected_codes = state.observe(frame)
            assert keys[i] == key and tuple(codes[i]) == expected_codes
            np.testing.assert_allclose(z[i], state.z, rtol=0, atol=1e-12)
            codes_seen.update(expected_codes)
            state.push(ACTION_TABLE[actions[r[i]]], frame)
        batch.push(actions[r], ys)
    assert VISIBLE in codes_seen and len(codes_seen) >= 3  # visible, warming up, lost sides


def test_tile_rows_of_a_batch_are_each_states_rows():
    coder = TileCoder(
        TileSpec.random(
            (2, 3), n_tilings=5, widths=(0.5, 2.0), size=4096, seed=3, groups=[(0, 1), (1,)]
        )
    )
    rng = np.random.default_rng(0)
    z = rng.normal(0, 2, (50, 5))
    codes = rng.choice([VISIBLE, 1, 3, 5], size=(50, 2))
    rows = coder.active_many(z, codes)
    assert rows.shape == (50, coder.n_active)
    for i in range(50):
        np.testing.assert_array_equal(rows[i], coder.active(z[i], tuple(codes[i])))


@pytest.mark.parametrize(
    ("dims", "groups", "size"),
    [((2, 3), [(0, 1), (1,)], 4096), ((1,), [(0,)], 1), ((2, 1, 2), [(0, 1, 2)], 1 << 20)],
    ids=["two_groups", "one_row", "the_default_size"],
)
def test_the_compiled_tile_rows_and_values_are_numpys_bit_for_bit(dims, groups, size):
    coder = TileCoder(
        TileSpec.random(dims, n_tilings=6, widths=(0.5, 2.0), size=size, seed=4, groups=groups)
    )
    rng = np.random.default_rng(1)
    for scale in (1e-3, 1.0, 1e3):
        z = rng.normal(0, scale, (200, sum(dims)))
        codes = rng.choice([VISIBLE, VISIBLE, 1, 2, 3, 5], size=(200, len(dims)))
        rows = tile_rows(coder, z, codes)
        assert rows.dtype == np.intp
        np.testing.assert_array_equal(rows, coder.active_many(z, codes))
        W = rng.normal(0, 1, (size, len(ACTION_TABLE)))
        assert tile_values(W, rows).tobytes() == W[rows].sum(axis=1).tobytes()


def sparse_q(n_rows, W, margin=0.0, gap=0.0):
    agent = SparseQ(
        LearnerConfig(
            n_features=n_rows,
            n_active=4,
            alpha=0.4,
            gamma=0.9,
            epsilon=0.0,
            imitation_margin=margin,
            action_gap=gap,
        ),
        np.random.default_rng(0),
    )
    agent.W[:] = W
    return agent


def disjoint_rows(rng, k, n_active, n_rows):
    return rng.permutation(n_rows)[: k * n_active].reshape(k, n_active).astype(np.intp)


@pytest.mark.parametrize("gap", [0.0, 0.5])
def test_a_batch_of_transitions_on_distinct_rows_makes_the_single_learners_updates(gap):
    rng = np.random.default_rng(5)
    n_rows, k = 400, 20
    W = rng.normal(0, 1, (n_rows, 7))
    x, x_next = disjoint_rows(rng, k, 4, n_rows // 2), disjoint_rows(rng, k, 4, n_rows // 2) + 200
    a, r = rng.integers(0, 7, k), rng.normal(0, 1, k)
    tau, terminal = rng.integers(1, 6, k), rng.random(k) < 0.3
    single = sparse_q(n_rows, W, gap=gap)
    expected = [
        single.update(
            x[i], int(a[i]), r[i], int(tau[i]), None if terminal[i] else x_next[i], greedy=True
        )
        for i in range(k)
    ]
    batch = BatchTileQ(W.copy(), alpha=0.4, gamma=0.9, action_gap=gap, rng=np.random.default_rng(0))
    deltas = batch.update(x, a, r, tau, x_next, terminal)
    np.testing.assert_allclose(deltas, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch.W, single.W, rtol=0, atol=1e-12)


def test_a_batch_of_labels_on_distinct_rows_makes_the_single_learners_imitation_steps():
    rng = np.random.default_rng(6)
    n_rows, k = 400, 25
    W = rng.normal(0, 0.3, (n_rows, 7))
    x, labels = disjoint_rows(rng, k, 4, n_rows), rng.integers(0, 7, k)
    single = sparse_q(n_rows, W, margin=0.5)
    expected = [single.imitate(x[i], int(labels[i])) for i in range(k)]
    batch = BatchTileQ(
        W.copy(), alpha=0.4, gamma=0.9, imitation_margin=0.5, rng=np.random.default_rng(0)
    )
    np.testing.assert_allclose(batch.imitate(x, labels), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch.W, single.W, rtol=0, atol=1e-12)
    assert 0 < np.count_nonzero(expected) < k  # some labels led by the margin already


def test_bad_learner_settings_are_refused():
    with pytest.raises(ConfigError, match="alpha"):
        BatchTileQ(np.zeros((4, 7)), alpha=0.0, gamma=0.9, rng=np.random.default_rng(0))


def tiles_bundle(estimators, seed=1, hold_rule="state"):
    spec = TileSpec.random(DIMS, n_tilings=6, widths=(1.0,), size=2048, seed=seed)
    q = np.random.default_rng(seed).normal(0, 1, (spec.size, len(ACTION_TABLE)))
    return ModelBundle(
        robot="r2",
        task="shoot",
        version=3,
        created_s=0.0,
        objects=tuple(estimators),
        q_table=q,
        policy="tiles",
        hold_cap_steps=5,
        hold_rule=hold_rule,
        width_px=WIDTH_PX,
        tiles=spec,
    )


@pytest.mark.parametrize("hold_rule", ["state", "fixed"])
def test_the_batched_bundle_policy_picks_the_robots_actions_on_recorded_streams(stream, hold_rule):
    _, _, _, estimators = stream
    bundle = tiles_bundle(estimators, hold_rule=hold_rule)
    batch = BatchTilePolicy(bundle, N_ENVS, np.random.default_rng(0))
    robots = [TilePolicy(bundle, rng=np.random.default_rng(0)) for _ in range(N_ENVS)]
    held = 0
    for _, _, new, ys in frames(stream):
        batch.reset(new)
        for i in new:
            robots[i].reset()
        got = batch.act(ys)
        for i, robot in enumerate(robots):
            frame = {name: v[i] for name, v in ys.items()}
            action = robot.act(frame)
            robot.push(action, frame)
            assert got[i] == action
        held += int((batch.hold.held > 1).sum())
        if hold_rule == "fixed":  # a decision every 5 frames of an episode, whatever the key
            assert set(batch.hold.held.tolist()) <= {1, 2, 3, 4, 5}
    assert held > 0  # actions were held, not only re-decided


def test_a_tabular_bundle_is_not_run_as_tiles(stream):
    _, _, _, estimators = stream
    bundle = tiles_bundle(estimators)
    tabular = ModelBundle(
        robot="r2",
        task="shoot",
        version=1,
        created_s=0.0,
        objects=tuple(estimators),
        q_table=np.zeros((1, 7)),
        policy="tabular",
    )
    with pytest.raises(ConfigError, match="tiles bundles, got kind 'tabular'"):
        BatchTilePolicy(tabular, 2, np.random.default_rng(0))
    assert BatchTilePolicy(bundle, 2, np.random.default_rng(0)).coder.n_active == 6


def test_many_envs_on_one_state_move_it_as_updates_in_a_row_would():
    rows = np.arange(4, dtype=np.intp)
    x = np.tile(rows, (64, 1))  # 64 envs in one state, all towards target 1
    batch = BatchTileQ(np.zeros((4, 7)), alpha=0.5, gamma=0.9, rng=np.random.default_rng(0))
    batch.update(
        x,
        np.zeros(64, dtype=np.int64),
        np.ones(64),
        np.ones(64, dtype=np.int64),
        x,
        np.ones(64, dtype=np.bool_),
    )
    q = batch.values(x[:1])[0, 0]
    assert q == pytest.approx(1.0 - 0.5**64)  # not 64 x 0.5 past the target
    single = BatchTileQ(np.zeros((4, 7)), alpha=0.5, gamma=0.9, rng=np.random.default_rng(0))
    for _ in range(3):
        single.update(
            x[:1],
            np.zeros(1, dtype=np.int64),
            np.ones(1),
            np.ones(1, dtype=np.int64),
            x[:1],
            np.ones(1, dtype=np.bool_),
        )
    assert single.values(x[:1])[0, 0] == pytest.approx(1.0 - 0.5**3)


def test_a_polyak_average_follows_the_batched_updates_exactly():
    rng = np.random.default_rng(9)
    W = rng.normal(0, 1, (300, 7))
    batch = BatchTileQ(W, alpha=0.3, gamma=0.9, rng=np.random.default_rng(0))
    average = PolyakAverage(W, 0.1)
    batch.on_move = average.moved_cells
    dense = W.copy()
    for _ in range(20):
        x = rng.integers(0, 300, (16, 4)).astype(np.intp)
        batch.update(
            x,
            rng.integers(0, 7, 16),
            rng.normal(0, 1, 16),
            np.ones(16, dtype=np.int64),
            x,
            rng.random(16) < 0.5,
        )
        average.end_episode(3)
        dense += (1 - 0.9**3) * (W - dense)
    np.testing.assert_allclose(average.weights(), dense, rtol=0, atol=1e-9)
