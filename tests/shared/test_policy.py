import itertools

import numpy as np
import pytest
from bundle_factory import random_bundle, random_estimator

from cvarl.shared.bundle import Estimator
from cvarl.shared.policy import ObjectState, Policy, StatePipeline


def reference_mu(est, u, y, t):
    """mu(t) from full arrays, the paper's past-vector order, written independently."""
    past_u = [u[t - k] for k in range(1, est.l + 1)]
    past_y = [y[t - k] for k in range(1, est.l + 1)]
    p = np.concatenate(past_u + past_y)
    return est.U_n @ (p - est.p_mean)


def random_record(l, n, seed, steps=30):
    """A random goal estimator and a record of held-action inputs and pixel outputs."""
    est = random_estimator("goal", l=l, n=n, seed=l * 10 + n + seed)
    rng = np.random.default_rng(seed)
    u = rng.integers(-1, 2, size=(steps, 2)).astype(float)
    y = rng.normal(size=(steps, est.q)) * 50
    return est, u, y


@pytest.mark.parametrize("l,n", [(1, 1), (2, 2), (3, 4)])
def test_mu_matches_past_vector_order_step_by_step(l, n):
    est, u, y = random_record(l, n, seed=1)
    obj = ObjectState(est)
    for t in range(len(u)):
        mu = obj.mu()
        if t < l:
            assert np.isnan(mu).all()
        else:
            np.testing.assert_allclose(mu, reference_mu(est, u, y, t), rtol=1e-12, atol=1e-12)
        obj.push(u[t], y[t])


@pytest.mark.parametrize("l,n", [(1, 1), (2, 2), (3, 4)])
def test_mu_next_is_mu_one_step_on_with_the_mean_input(l, n):
    est, u, y = random_record(l, n, seed=2)
    obj = ObjectState(est)
    for t in range(len(u)):
        mu = obj.mu_next(y[t])
        if t < l - 1:
            assert mu is None
        else:
            at_mean = u.copy()
            at_mean[t] = est.p_mean[:2]
            expected = reference_mu(est, at_mean, y, t + 1)
            np.testing.assert_allclose(mu, expected, rtol=1e-12, atol=1e-12)
        obj.push(u[t], y[t])


def test_mu_next_needs_the_current_frame_and_the_last_l_minus_1():
    est = random_estimator("ball", l=3, n=2, seed=5)
    obj = ObjectState(est)
    seen, unseen = np.array([300.0, 200.0]), np.full(2, np.nan)
    for y in (unseen, seen, seen):  # t-3 .. t-1: only t-3 was not visible
        obj.push([1.0, 0.0], y)
    assert obj.discrete(seen) == obj.warming_up  # mu(t) still has t-3 in its window
    assert obj.mu_next(seen) is not None
    assert obj.mu_next(unseen) is None
    obj.push([1.0, 0.0], unseen)  # now t-1 was not visible
    assert obj.mu_next(seen) is None


def test_order_is_inputs_first_newest_first():
    # U_n picks single coordinates of p: row k selects p[k].
    est = Estimator(
        object="ball",
        kind="ball",
        m=2,
        q=2,
        l=2,
        n=8,
        U_n=np.eye(8),
        p_mean=np.zeros(8),
        edges=np.tile([-1.0, 1.0], (8, 1)),
    )
    obj = ObjectState(est)
    obj.push([1.0, 2.0], np.array([10.0, 20.0]))  # t-2
    obj.push([3.0, 4.0], np.array([30.0, 40.0]))  # t-1
    np.testing.assert_array_equal(obj.mu(), [3, 4, 1, 2, 30, 40, 10, 20])


def test_discrete_bins_and_visibility_values():
    est = Estimator(
        object="ball",
        kind="ball",
        m=2,
        q=2,
        l=1,
        n=2,
        U_n=np.array([[0, 0, 1.0, 0], [0, 0, 0, 1.0]]),
        p_mean=np.zeros(4),
        edges=np.tile([-1.0, 1.0], (2, 1)),
    )
    obj = ObjectState(est)
    assert obj.cardinality == 3**2 + 2
    visible = np.array([0.0, 0.0])
    assert obj.discrete(visible) == 10  # warming up (B**n + 1)
    assert obj.discrete(np.array([np.nan, np.nan])) == 9  # not visible wins
    cases = {
        (-2.0, -2.0): 0,
        (-1.0, -2.0): 1,
        (1.0, -2.0): 2,
        (0.5, 1.0): 1 + 2 * 3,
        (-1.5, 0.99): 0 + 1 * 3,
        (5.0, 5.0): 8,
    }
    for (a, b), expected in cases.items():
        obj.reset()
        obj.push([0.0, 0.0], np.array([a, b]))
        assert obj.discrete(visible) == expected, (a, b)


def test_invisible_pair_in_window_warms_up_until_it_leaves():
    est = random_estimator("ball", l=2, n=1)
    obj = ObjectState(est)
    vis = np.array([100.0, 100.0])
    nan = np.full(2, np.nan)
    obj.push([1, 0], vis)
    obj.push([1, 0], nan)
    assert obj.discrete(vis) == obj.warming_up
    obj.push([1, 0], vis)
    assert obj.discrete(vis) == obj.warming_up
    obj.push([1, 0], vis)
    assert obj.discrete(vis) < obj.not_visible


def test_encode_decode_round_trip_every_state():
    objs = (
        random_estimator("ball", n=2),
        random_estimator("goal", n=1, seed=3),
        random_estimator("robot", n=1, seed=4, edges=(-1.0, 0.0, 1.0)),
    )
    pipe = StatePipeline(objs)
    assert pipe.cardinalities == [11, 5, 6]
    assert pipe.n_states == 11 * 5 * 6
    seen = set()
    for index in range(pipe.n_states):
        values = pipe.decode_state(index)
        assert pipe.encode_state(values) == index
        seen.add(values)
    assert seen == set(itertools.product(range(11), range(5), range(6)))
    with pytest.raises(ValueError, match="outside"):
        pipe.decode_state(pipe.n_states)
    with pytest.raises(ValueError, match="outside"):
        pipe.encode_state((11, 0, 0))


def test_state_is_mixed_radix_of_object_values():
    objs = (random_estimator("ball", n=2), random_estimator("goal", n=1, seed=3))
    pipe = StatePipeline(objs)
    ys = {"ball": np.array([1.0, 2.0]), "goal": np.full(8, np.nan)}
    assert pipe.values(ys) == (10, 3)
    assert pipe.state(ys) == 10 + 3 * 11
    with pytest.raises(KeyError, match="goal"):
        pipe.state({"ball": ys["ball"]})


def test_policy_greedy_with_random_ties():
    bundle = random_bundle(q_table=np.zeros((11 * 5, 7)))
    q = np.array(bundle.q_table)
    policy = Policy(bundle, rng=np.random.default_rng(0))
    ys = {"ball": np.array([1.0, 2.0]), "goal": np.full(8, np.nan)}
    state = policy.state(ys)
    picks = {policy.act(ys) for _ in range(200)}
    assert picks == set(range(7))  # all tied
    q[state] = [0, 5, 1, 5, 0, 0, 0]
    tied = Policy(random_bundle(q_table=q), rng=np.random.default_rng(0))
    assert {tied.act(ys) for _ in range(100)} == {1, 3}
    q[state, 6] = 9
    best = Policy(random_bundle(q_table=q))
    assert best.act(ys) == 6 and best.last_state == state


def test_policy_push_uses_the_action_table():
    bundle = random_bundle()
    policy = Policy(bundle)
    ys = {"ball": np.array([1.0, 2.0]), "goal": np.arange(8.0)}
    policy.push(2, ys)
    np.testing.assert_array_equal(policy.pipeline.objects[0]._u[0], [1.0, -1.0])
    np.testing.assert_array_equal(policy.action_vector(4), [-1.0, 0.0])


def test_policy_rejects_mis_shaped_q_table():
    with pytest.raises(ValueError, match="expected"):
        Policy(random_bundle(q_table=np.zeros((3, 7))))


def test_two_policies_same_inputs_same_states():
    rng = np.random.default_rng(5)
    bundle = random_bundle()
    a, b = (
        Policy(bundle, rng=np.random.default_rng(1)),
        Policy(bundle, rng=np.random.default_rng(1)),
    )
    for _ in range(50):
        ys = {"ball": rng.normal(size=2) * 3, "goal": rng.normal(size=8) * 3}
        if rng.random() < 0.2:
            ys["ball"][:] = np.nan
        act_a, act_b = a.act(ys), b.act(ys)
        assert (act_a, a.last_state) == (act_b, b.last_state)
        a.push(act_a, ys)
        b.push(act_b, ys)


def test_last_mu_is_the_state_that_discrete_quantized():
    est = random_estimator("ball", l=2, n=3, seed=5)
    obj = ObjectState(est)
    rng = np.random.default_rng(2)
    for _ in range(3):
        obj.push(rng.integers(-1, 2, size=2).astype(float), rng.normal(size=est.q) * 50)
    value = obj.discrete(np.array([100.0, 200.0]))
    assert value < obj.not_visible
    np.testing.assert_array_equal(obj.last_mu, obj.mu().copy())
