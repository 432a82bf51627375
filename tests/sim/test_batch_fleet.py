"""The fleet's game in the batched world starts, judges and plays as the pymunk env does."""

import numpy as np
import pytest

from cvarl.offboard.cva import fit_cva
from cvarl.offboard.identification.export import estimator_from_model
from cvarl.offboard.learning.batch_encoders import BatchRepresentation
from cvarl.offboard.learning.batch_training import BatchTraining
from cvarl.offboard.learning.episodes import Curriculum
from cvarl.offboard.learning.learners import BatchTileQ
from cvarl.offboard.learning.qlearning import LearnerConfig, SparseQ
from cvarl.offboard.learning.scoring import bundle_success, evaluate_bundle
from cvarl.offboard.learning.tasks import task_config
from cvarl.shared.bundle import ModelBundle
from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import HoldConfig
from cvarl.shared.tiles import TileCoder, TileSpec
from cvarl.sim.batch_behaviors import make_batch_behavior
from cvarl.sim.batch_canonical import BatchCanonicalState
from cvarl.sim.batch_check import explore
from cvarl.sim.batch_env import EVENTS
from cvarl.sim.batch_fleet import BatchFleetEnv, BehaviorPartners
from cvarl.sim.behaviors import STOP, make_behavior, remembers
from cvarl.sim.fleet_game import LEARNER_SUCCESS, FleetGameEnv

CONFIG = task_config(450)
SEED = 4_000


def test_every_env_starts_as_the_fleets_trial_of_its_seed():
    env = BatchFleetEnv(5, CONFIG, role="passer")
    single = FleetGameEnv(CONFIG, role="passer")
    env.reset(seed=SEED)
    assert env.seeds.tolist() == list(range(SEED, SEED + 5))
    for i in range(5):
        _, info = single.reset(seed=SEED + i)
        truth = env.truth(i)
        np.testing.assert_allclose(truth["pose"], info["pose"], atol=1e-12)
        np.testing.assert_allclose(truth["ball"], info["ball"], atol=1e-12)
        np.testing.assert_allclose(truth["other"], info["other"], atol=1e-12)
    truths = env.truths()  # what a teacher reads: the single env's info, "touched" in
    assert [t["touched"] for t in truths] == [False] * 5
    assert set(truths[0]) == set(info) - {"event"}
    # An episode that ends takes the next trial seed.
    stop = np.full(5, STOP)
    for _ in range(CONFIG.env.max_steps):
        env.step(stop)
    assert env.seeds.tolist() == list(range(SEED + 5, SEED + 10))


def hand_coded_events(role, n_starts):
    """Each start's ending event: the role's hand-coded controller, both worlds."""
    success = LEARNER_SUCCESS[role]
    env = BatchFleetEnv(n_starts, CONFIG, role=role)
    teachers = BehaviorPartners([make_behavior(role, CONFIG) for _ in range(n_starts)])
    env.reset(seed=SEED)
    teachers.reset(np.arange(n_starts), env.seeds.copy())
    batched = np.zeros(n_starts, dtype=np.int64)
    active = np.ones(n_starts, dtype=np.bool_)
    while active.any():
        actions = np.array(
            [t.act(truth) for t, truth in zip(teachers.behaviors, env.truths(), strict=True)]
        )
        for t, a in zip(teachers.behaviors, actions, strict=True):
            t.executed(int(a))
        _, _, terminated, truncated, infos = env.step(actions)
        ended = active & (terminated | truncated)
        batched[ended] = infos["event"][ended]
        active &= ~ended
    single, controller = FleetGameEnv(CONFIG, role=role), make_behavior(role, CONFIG)
    pymunk = []
    for seed in range(SEED, SEED + n_starts):
        _, info = single.reset(seed=seed)
        controller.reset(seed)
        while True:
            action = controller.act(info)
            controller.executed(action)
            _, _, terminated, truncated, info = single.step(action)
            if terminated or truncated:
                break
        pymunk.append(info.get("event") == success)
    return batched == EVENTS.index(success), np.array(pymunk)


@pytest.mark.parametrize("role", ["passer", "shooter"])
@pytest.mark.parametrize(
    "starts", [120, pytest.param(1000, marks=pytest.mark.slow, id="1000-starts")]
)
def test_the_hand_coded_pair_succeeds_alike_in_both_worlds(role, starts):
    batched, pymunk = hand_coded_events(role, starts)
    assert 0.2 < pymunk.mean() < 0.9  # neither world's rule is trivially met or never
    assert abs(batched.mean() - pymunk.mean()) <= 0.03
    assert np.mean(batched == pymunk) >= 0.9  # start by start, not only on average


def test_an_unknown_role_is_refused():
    with pytest.raises(ConfigError, match="role: expected one of"):
        BatchFleetEnv(2, CONFIG, role="keeper")


def test_training_guided_by_the_teacher_learns_a_policy_that_passes_in_both_worlds():
    estimators = _passer_estimators()
    dims = (4, 3)
    spec = TileSpec.random(dims, n_tilings=8, widths=(2.0,), size=1 << 14, seed=0)
    agent = SparseQ(
        LearnerConfig(
            n_features=spec.size,
            n_active=spec.n_active,
            alpha=0.5,
            epsilon=0.05,
            imitation_margin=0.5,
        ),
        np.random.default_rng(0),
    )
    env = BatchFleetEnv(32, CONFIG, role="passer")
    teacher = make_batch_behavior("passer", CONFIG, 32)
    state = BatchCanonicalState(estimators, dims, width_px=CONFIG.camera.width_px, n_envs=32)
    config = agent.config
    q = BatchTileQ(
        agent.W, alpha=config.alpha, gamma=config.gamma, imitation_margin=0.5, rng=agent.rng
    )
    training = BatchTraining(
        env,
        BatchRepresentation(state, TileCoder(spec), spec.size),
        q,
        config=config,
        hold=HoldConfig(cap_steps=15),
        success="pass",
        teacher=teacher,
        guide_rate=0.3,
        curriculum=Curriculum(enabled=False),
        seed=70_000,
    )
    progress = training.run(320)
    assert progress.episodes >= 320 and progress.steps >= 320 * 10
    assert progress.successes > 0.2 * progress.episodes  # the teacher's share passes
    bundle = _tiles_bundle(estimators, spec, agent.W)
    greedy = bundle_success(
        lambda n: BatchFleetEnv(n, CONFIG, role="passer"), bundle, episodes=100, seed=80_000
    )
    assert greedy > 0.25, greedy  # exploring passes about 10%
    pymunk = evaluate_bundle(
        bundle,
        FleetGameEnv(CONFIG, role="passer"),
        "pass",
        episodes=100,
        seed_base=80_000,
    )
    assert abs(greedy - pymunk) <= 0.03, (greedy, pymunk)  # trained here, judged there


def _passer_estimators():
    u, y, episode = explore("batched", "pass", 8, 400, seed=21)
    return [
        estimator_from_model(fit_cva(u, y[name], l=2, n=n, episode=episode), object_name=name)
        for name, n in (("ball", 4), ("robot", 3))
    ]


def _tiles_bundle(estimators, spec, W):
    return ModelBundle(
        robot="r1",
        task="pass",
        version=1,
        created_s=0.0,
        objects=tuple(estimators),
        q_table=W,
        policy="tiles",
        hold_cap_steps=15,
        width_px=CONFIG.camera.width_px,
        tiles=spec,
    )


def test_only_memoryless_teachers_may_skip_the_frames_between_decisions():
    assert not remembers(make_behavior("shooter", CONFIG))  # the kicker: state in, action out
    assert remembers(make_behavior("passer", CONFIG))  # tracks the receiver and itself
