import numpy as np
import pytest

from cvarl.offboard.encoders import OracleEncoder, TabularFeatures, TileFeatures
from cvarl.offboard.experiments.distill import VoteCopy, distill, run_copy_episode
from cvarl.offboard.experiments.table2_work import _make_env
from cvarl.sim.behaviors import make_behavior


def test_vote_copy_takes_the_majority_action_of_a_discrete_state():
    copy = VoteCopy(n_features=4, n_actions=7, rng=np.random.default_rng(0))
    state = np.array([2])
    for action in (5, 5, 1):
        copy.vote(state, action)
    assert copy.act(state) == 5
    # Votes add over the active features: two tilings outvote one.
    copy.vote(np.array([0, 1]), 3)
    copy.vote(np.array([1]), 6)
    assert copy.act(np.array([0, 1])) == 3


def test_vote_copy_breaks_ties_at_random():
    copy = VoteCopy(n_features=1, n_actions=7, rng=np.random.default_rng(0))
    chosen = {copy.act(np.array([0])) for _ in range(200)}
    assert chosen == set(range(7))


def test_copy_of_the_shooter_on_true_state_shoots_and_following_needs_a_teacher():
    env = _make_env("shoot", 300, ("ball", "goal"))
    encoder = OracleEncoder("shoot")
    features = TileFeatures(encoder.dims, n_tilings=8, width=0.5, seed=0)
    shooter = make_behavior("shooter", env.config)
    copy = distill(
        env,
        "shoot",
        encoder,
        features,
        shooter,
        n_features=features.size,
        rounds=2,
        seeds=range(100, 140),
        rng=np.random.default_rng(0),
    )
    scored = [run_copy_episode(env, "shoot", encoder, features, copy, seed=s) for s in range(40)]
    # Doing nothing scores 0 on these starts; a copy that learned nothing acts at random
    # (ties) and scores about 5%.
    assert np.mean(scored) >= 0.2
    with pytest.raises(ValueError, match="teacher"):
        run_copy_episode(env, "shoot", encoder, features, copy, seed=0, follow_teacher=True)
    with pytest.raises(ValueError, match="rounds"):
        distill(
            env,
            "shoot",
            encoder,
            TabularFeatures(),
            shooter,
            n_features=8,
            rounds=0,
            seeds=[0],
            rng=np.random.default_rng(0),
        )
