import gymnasium as gym
import numpy as np
import pytest

import cvarl.sim  # noqa: F401
from cvarl.offboard.learning.encoders import OracleEncoder, TabularFeatures
from cvarl.offboard.learning.episodes import Curriculum, Guide, HoldConfig, run_episode
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ
from cvarl.shared.errors import ConfigError
from cvarl.sim.behaviors import make_behavior, play_episode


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


def _oracle_learner(task):
    """A task's env with a tabular learner on true state: env, encoder, features, agent."""
    env = gym.make(f"cvarl/{task.capitalize()}-v0").unwrapped
    features = TabularFeatures(1 << 12)
    agent = SparseQ(LearnerConfig(n_features=features.size), np.random.default_rng(0))
    return env, OracleEncoder(task), features, agent


def test_a_fully_guided_episode_follows_the_teacher_and_learns_its_values():
    env, encoder, features, agent = _oracle_learner("shoot")
    shooter = make_behavior("shooter", env.config)
    guided = run_episode(
        env,
        "shoot",
        encoder,
        features,
        agent,
        seed=3,
        epsilon=1.0,
        learn=True,
        hold=HoldConfig(enabled=False),
        guide=Guide(shooter, 1.0),
    )
    # The teacher alone, step by step, on the same start.
    _, info = play_episode(env, shooter, 3)
    steps = info["step"]
    assert (guided.event, guided.steps) == (info["event"], steps) == ("goal", steps)
    assert agent.W.max() > 0  # the goal's reward reached the Q-table
    with pytest.raises(ConfigError, match=r"guide\.rate"):
        Guide(shooter, 1.5)


class _Recording:
    """A teacher that records how it is called, driving like the passer."""

    def __init__(self, inner):
        self.inner, self.acts, self.executed_actions = inner, 0, []

    def reset(self, seed=None):
        self.inner.reset(seed)

    def act(self, truth):
        self.acts += 1
        return self.inner.act(truth)

    def executed(self, action):
        self.executed_actions.append(action)
        self.inner.executed(action)


def test_a_partly_guided_teacher_sees_every_step_and_every_applied_action():
    env, encoder, features, agent = _oracle_learner("pass")
    teacher = _Recording(make_behavior("passer", env.config))
    outcome = run_episode(
        env,
        "pass",
        encoder,
        features,
        agent,
        seed=4,
        epsilon=0.5,
        learn=True,
        hold=HoldConfig(cap_steps=5),
        guide=Guide(teacher, 0.3),
    )
    # One label per step (the reset's and every step's but the last), one applied action
    # per step; most decisions were not the teacher's, so labels and actions differ.
    assert teacher.acts == outcome.steps
    assert len(teacher.executed_actions) == outcome.steps
    assert outcome.decisions < outcome.steps
