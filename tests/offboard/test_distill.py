import numpy as np
import pytest

from cvarl.offboard.experiments.distill import VoteCopy, distill, run_copy_episode
from cvarl.offboard.experiments.table2_work import _make_env
from cvarl.offboard.learning.encoders import OracleEncoder, TabularFeatures, TileFeatures
from cvarl.offboard.learning.episodes import HoldConfig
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


class _CountingCopy(VoteCopy):
    """A copy that counts its decisions."""

    def __init__(self, n_features):
        super().__init__(n_features, 7, np.random.default_rng(0))
        self.decisions = 0

    def act(self, x):
        self.decisions += 1
        return 0  # stop: the episode runs to its timeout


class _ScriptedKey(OracleEncoder):
    """True state whose discrete key changes every ``period`` steps (never if 0)."""

    def __init__(self, period):
        super().__init__("shoot")
        self.period = period
        self.steps = 0

    def reset(self):
        super().reset()
        self.steps = 0

    def observe(self, ys, info):
        obs = super().observe(ys, info)
        obs.key = self.steps // self.period if self.period else 0
        self.steps += 1
        return obs


def test_a_held_copy_decides_at_the_cap_or_when_the_state_changes():
    env = _make_env("shoot", 23, ("ball", "goal"))
    features = TileFeatures(OracleEncoder("shoot").dims, n_tilings=4, width=1.0, seed=0)
    hold = HoldConfig(cap_steps=5)
    counted = {}
    for name, period, held in (("every", 0, None), ("cap", 0, hold), ("key", 3, hold)):
        copy = _CountingCopy(features.size)
        kwargs = {} if held is None else {"hold": held}
        run_copy_episode(env, "shoot", _ScriptedKey(period), features, copy, seed=3, **kwargs)
        counted[name] = copy.decisions
    # 23 steps: a decision at each; at steps 0, 5, ..., 20; at steps 0, 3, ..., 21.
    assert counted == {"every": 23, "cap": 5, "key": 8}
