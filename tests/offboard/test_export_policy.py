import numpy as np
import pytest

from cvarl.offboard.experiments.table2_setup import identify_task
from cvarl.offboard.experiments.table2_work import _make_env
from cvarl.offboard.learning.encoders import CvaEncoder, TabularFeatures
from cvarl.offboard.learning.export_policy import bundle_from_learner, q_table_from_learner
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ
from cvarl.shared.bundle import (
    decode_bundle,
    encode_bundle,
    generate_keypair,
    layout_state_count,
    sign_bundle,
    verify_bundle,
)
from cvarl.shared.policy import Policy


@pytest.fixture(scope="module")
def paper_estimators():
    models = identify_task("shoot", n_samples=3000, seed=0)
    return [models.paper[name] for name in models.objects]


def test_the_robot_runs_the_learners_greedy_policy_from_the_signed_bundle(paper_estimators):
    features = TabularFeatures(1 << 14)
    agent = SparseQ(LearnerConfig(n_features=features.size), np.random.default_rng(0))
    agent.W = np.random.default_rng(1).normal(size=agent.W.shape)  # no ties
    private, public = generate_keypair()
    bundle = bundle_from_learner(
        robot="r1",
        task="shoot",
        version=3,
        estimators=paper_estimators,
        agent=agent,
        features=features,
        metrics={"success": 0.5},
    )
    shipped = decode_bundle(encode_bundle(sign_bundle(bundle, private)))
    verify_bundle(shipped, public, robot="r1")
    policy = Policy(shipped)
    encoder = CvaEncoder(paper_estimators, width_px=640)
    env = _make_env("shoot", 300, ("ball", "goal"))
    _, info = env.reset(seed=5)
    ys = env.features()
    rng = np.random.default_rng(2)
    states = set()
    for _ in range(150):
        obs = encoder.observe(ys, info)
        learner = agent.greedy(features.active(obs))
        assert policy.act(ys) == learner
        assert policy.last_state == obs.key
        states.add(obs.key)
        action = learner if rng.random() < 0.5 else int(rng.integers(7))
        _, _, terminated, truncated, info = env.step(action)
        encoder.push(action, ys)
        policy.push(action, ys)
        ys = env.features()
        if terminated or truncated:
            break
    assert len(states) >= 5  # the comparison crossed many states, not one


def test_a_table_too_small_for_the_layout_is_refused(paper_estimators):
    n_states = layout_state_count(paper_estimators)
    features = TabularFeatures(n_states - 1)
    agent = SparseQ(LearnerConfig(n_features=features.size), np.random.default_rng(0))
    with pytest.raises(ValueError, match=f"size >= {n_states}"):
        q_table_from_learner(agent, features, n_states)
