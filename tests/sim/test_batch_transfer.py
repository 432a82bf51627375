"""A policy trained in the batched world keeps its score when the pymunk world scores it.

Tabular Q-learning over the robot's CVA states (ball, goal, line; l <= 2, leading 2
states each), trained in the batched Shoot task with Learning from Easy Missions, then
its greedy policy scored on the same starts in both worlds, ties broken at random in
both as the robot's policy breaks them. Issue 28: the loss when scored in pymunk is at
most 3 points. The smaller form trains 1M steps and scores 200 easy starts (difficulty
0) and 100 at the difficulty training reached; the larger trains 3M steps and scores
1,000 starts at that difficulty and at the default starts. Both are training runs (the
smaller one 60-80 s on 2 cores under two pytest workers), so both are marked ``slow``
and run in ``make reliability``; ``make test`` keeps the same transfer check on the
trainer's own learner (``test_batch_fleet.py``: 320 guided episodes, greedy success in
both worlds within 3 points).
"""

import numpy as np
import pytest

from cvarl.offboard.cva import fit_cva, identify
from cvarl.offboard.identification.export import estimator_from_model
from cvarl.offboard.learning.batch_tabular import learn
from cvarl.offboard.learning.episodes import Curriculum
from cvarl.offboard.learning.learners import BatchQ
from cvarl.offboard.learning.scoring import TablePlayer, TablePolicy, evaluate, greedy_success
from cvarl.sim.batch_check import explore
from cvarl.sim.batch_env import BatchShootEnv
from cvarl.sim.batch_states import BatchStates
from cvarl.sim.envs import ShootEnv


@pytest.fixture(scope="module")
def estimators():
    u, y, episode = explore("batched", "shoot", 10, 500, seed=50_000)
    out = []
    for name in ("ball", "goal", "line"):
        model = identify(u, y[name], l_max=2, episode=episode).model
        if model.n > 2:
            model = fit_cva(u, y[name], l=model.l, n=2, episode=episode)
        out.append(estimator_from_model(model, object_name=name))
    return out


def train(estimators, n_envs, vector_steps):
    envs = BatchShootEnv(num_envs=n_envs)
    states = BatchStates(estimators, n_envs)
    q = BatchQ(states.n_states, alpha=0.5, gamma=0.99, rng=np.random.default_rng(0))
    curriculum = Curriculum(enabled=True, threshold=0.5, window=n_envs)
    envs.reset(seed=70_000, options={"difficulty": curriculum.difficulty})
    return learn(envs, states, q, vector_steps, epsilon=0.1, curriculum=curriculum)


def scores(estimators, q, n_starts, difficulty):
    rng = np.random.default_rng(80_000)
    batched = greedy_success(
        TablePolicy(estimators, q.Q, n_starts, rng),
        BatchShootEnv(num_envs=n_starts),
        seed=80_000,
        success="goal",
        difficulty=difficulty,
    )
    player = TablePlayer(estimators, q.Q, rng)
    pymunk = evaluate(
        player, ShootEnv(), "shoot", episodes=n_starts, seed_base=80_000, difficulty=difficulty
    )
    return {"batched": float(batched.mean()), "pymunk": pymunk}


@pytest.mark.slow
@pytest.mark.timeout(600)  # 137 s seen beside another worker and other work on the machine
def test_a_policy_trained_in_the_batched_world_scores_alike_in_pymunk(estimators):
    q, stats = train(estimators, 512, 2000)
    assert stats.episodes > 0 and stats.successes > 0
    easy = scores(estimators, q, 200, 0.0)
    assert easy["batched"] > 0.5, easy  # it learned something to transfer
    assert easy["batched"] - easy["pymunk"] <= 0.03, easy
    reached = scores(estimators, q, 100, stats.difficulty)
    assert reached["batched"] - reached["pymunk"] <= 0.03, (stats.difficulty, reached)


@pytest.mark.slow
@pytest.mark.timeout(900)  # over the default 300 s beside another worker under load 5-15
def test_a_policy_trained_on_3m_steps_loses_at_most_3_points_in_pymunk(estimators):
    q, stats = train(estimators, 1024, 3000)
    for difficulty in (stats.difficulty, 1.0):
        got = scores(estimators, q, 1000, difficulty)
        assert got["batched"] - got["pymunk"] <= 0.03, (difficulty, got)
