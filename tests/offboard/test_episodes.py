import gymnasium as gym
import numpy as np

import cvarl.sim  # noqa: F401
from cvarl.offboard.encoders import OracleEncoder, TabularFeatures
from cvarl.offboard.experiments.episodes import Curriculum, HoldConfig, run_episode
from cvarl.offboard.qlearning import LearnerConfig, SparseQ


def test_curriculum_promotes_only_on_a_full_good_window():
    lem = Curriculum(enabled=True, step=0.25, threshold=0.5, window=4)
    for success in (True, True, False):
        lem.record(success)
    assert lem.difficulty == 0.0
    lem.record(False)  # window full at 50%
    assert lem.difficulty == 0.25
    for _ in range(4):
        lem.record(False)
    assert lem.difficulty == 0.25
    assert Curriculum(enabled=False).difficulty == 1.0


def test_holding_makes_fewer_decisions_than_steps_and_episodes_are_seeded():
    env = gym.make("cvarl/Shoot-v0").unwrapped
    features = TabularFeatures(1 << 12)
    encoder = OracleEncoder("shoot")

    def episode(hold):
        agent = SparseQ(LearnerConfig(n_features=features.size), np.random.default_rng(0))
        return run_episode(env, "shoot", encoder, features, agent, seed=3, epsilon=1.0, hold=hold)

    held = episode(HoldConfig(cap_steps=15))
    assert held.decisions < held.steps
    unheld = episode(HoldConfig(enabled=False))
    assert unheld.decisions == unheld.steps
    assert episode(HoldConfig(cap_steps=15)) == held
