"""The batched hand-coded controllers pick the scalar ones' actions, state by state.

Each test plays envs of the batched world with a controller's scalar copies (one per env)
and its batched twin side by side: at every step both see the same true states (the
scalar ones as the truth dicts a teacher reads, the twin as arrays), each scalar action is
recorded with its state, and the twin must pick that action on every recorded state. The
robot is driven by the scalar controller with random held actions in between, and both are
told the applied action (a passer's memory), so the states include the ones a learner
guided by a teacher brings about.
"""

import math
from collections import Counter

import numpy as np
import pytest

from cvarl.offboard.learning.tasks import task_config
from cvarl.shared.errors import ConfigError
from cvarl.sim.batch_behaviors import batch_behavior, make_batch_behavior
from cvarl.sim.batch_env import BatchPassEnv, BatchPassMovingEnv
from cvarl.sim.batch_fleet import BatchFleetEnv, BehaviorPartners
from cvarl.sim.batch_kinematics import hypot, select
from cvarl.sim.batch_truth import BatchTruth, world_truth
from cvarl.sim.behaviors import make_behavior, remembers

CONFIG = task_config(450)
MOVING = task_config(450, receiver="crossing")
N_ENVS, STEPS = 8, 200  # 1,600 recorded states per controller
MIN_STATES = 1_000


class Twins:
    """A controller's scalar copies and its batched twin, compared at every call.

    Args:
        name: The controller (a name of ``make_behavior``).
        config: The simulator's settings.
        n: Envs.
    """

    def __init__(self, name, config, n):
        self.name = name
        self.scalar = [make_behavior(name, config) for _ in range(n)]
        self.batched = make_batch_behavior(name, config, n)
        self.states = 0
        self.actions = Counter()

    def reset(self, index, seeds):
        for i, seed in zip(index, seeds, strict=True):
            self.scalar[i].reset(int(seed))
        self.batched.reset(index, seeds)

    def act(self, truths, truth, index=None):
        """Return the scalar actions on ``truths`` after checking the twin's on ``truth``."""
        which = range(len(self.scalar)) if index is None else index
        want = np.array([self.scalar[i].act(t) for i, t in zip(which, truths, strict=True)])
        got = self.batched.act(truth, index)
        bad = np.flatnonzero(got != want)
        assert not len(bad), (
            f"{self.name}: batched {got[bad[0]]} != scalar {want[bad[0]]} "
            f"on {truths[bad[0]]} ({len(bad)} of {len(want)} rows differ)"
        )
        self.states += len(want)
        self.actions.update(want.tolist())
        return want

    def executed(self, actions):
        for behavior, action in zip(self.scalar, actions, strict=True):
            behavior.executed(int(action))
        self.batched.executed(actions)


def explored(actions, rng, holds):
    """Return ``actions`` with random held actions in some envs (``holds``: (left, action))."""
    left, held = holds
    start = (left <= 0) & (rng.random(len(actions)) < 0.05)
    left[start] = rng.integers(5, 40, start.sum())
    held[start] = rng.integers(0, 7, start.sum())
    left -= 1
    return np.where(left >= 0, held, actions)


def play_learner(name, role, config, *, subset=False, seed=0):
    """Drive robot 0 of the fleet's game (``role``) by ``name``; return the twins."""
    env = BatchFleetEnv(N_ENVS, config, role=role)
    twins = Twins(name, config, N_ENVS)
    env.reset(seed=10_000 + seed)
    twins.reset(np.arange(N_ENVS), env.seeds.copy())
    rng = np.random.default_rng(seed)
    holds = (np.zeros(N_ENVS, dtype=np.int64), np.zeros(N_ENVS, dtype=np.int64))
    for _ in range(STEPS):
        index = None
        if subset:  # a memoryless teacher is asked only where a decision needs it
            index = np.flatnonzero(rng.random(N_ENVS) < 0.5)
        actions = twins.act(env.truths(index), env.batch_truth(index), index)
        if index is not None:
            full = rng.integers(0, 7, N_ENVS)
            full[index] = actions
            actions = full
        actions = explored(actions, rng, holds)
        twins.executed(actions)
        _, _, terminated, truncated, _ = env.step(actions)
        ended = np.flatnonzero(terminated | truncated)
        twins.reset(ended, env.seeds[ended])
    return twins


@pytest.mark.parametrize(
    ("name", "role", "config", "subset"),
    [
        ("shooter", "shooter", CONFIG, True),
        ("passer", "passer", CONFIG, False),
        ("passer_still", "passer", CONFIG, False),
        ("passer", "passer", MOVING, False),  # its receiver turns back at the walls
        ("move_to_ball", "shooter", CONFIG, True),
        ("stationary", "passer", CONFIG, True),
    ],
    ids=["shooter", "passer", "passer_still", "passer_moving", "move_to_ball", "stationary"],
)
def test_the_learners_teacher_picks_the_scalar_action_on_every_state(name, role, config, subset):
    twins = play_learner(name, role, config, subset=subset)
    assert twins.states >= (MIN_STATES if not subset else MIN_STATES // 2)
    if name != "stationary":
        assert len(twins.actions) >= 4, twins.actions  # the states reach several branches


def test_the_memoryless_shooter_asked_at_some_decisions_counts_1000_states():
    twins = play_learner("shooter", "shooter", CONFIG, subset=True, seed=1)
    more = play_learner("shooter", "shooter", CONFIG, subset=True, seed=2)
    assert twins.states + more.states >= MIN_STATES


class ComparingPartners:
    """The fleet game's partner: scalar controllers per env, checked against the twin."""

    def __init__(self, twins):
        self.twins = twins
        self.behaviors = twins.scalar  # BehaviorPartners' view, for the world's truths

    def reset(self, index, seeds):
        self.twins.reset(index, seeds)

    def act(self, world):
        truths = world.truths(robot=1, other=0)  # no "touched": taken as touched
        actions = self.twins.act(truths, world_truth(world, robot=1, other=0))
        self.twins.executed(actions)
        return actions


@pytest.mark.parametrize("role", ["passer", "shooter"])
def test_the_fleet_partner_picks_the_scalar_action_on_every_state(role):
    partner = {"passer": "shooter", "shooter": "passer"}[role]
    twins = Twins(partner, CONFIG, N_ENVS)
    env = BatchFleetEnv(N_ENVS, CONFIG, role=role, partner=ComparingPartners(twins))
    env.reset(seed=20_000)
    learner = [make_behavior(role, CONFIG) for _ in range(N_ENVS)]
    for behavior, seed in zip(learner, env.seeds, strict=True):
        behavior.reset(int(seed))
    rng = np.random.default_rng(3)
    holds = (np.zeros(N_ENVS, dtype=np.int64), np.zeros(N_ENVS, dtype=np.int64))
    for _ in range(STEPS):
        actions = np.array([b.act(t) for b, t in zip(learner, env.truths(), strict=True)])
        actions = explored(actions, rng, holds)
        for behavior, action in zip(learner, actions, strict=True):
            behavior.executed(int(action))
        _, _, terminated, truncated, _ = env.step(actions)
        for i in np.flatnonzero(terminated | truncated):
            learner[i].reset(int(env.seeds[i]))
    assert twins.states >= MIN_STATES
    assert len(twins.actions) >= 4, twins.actions


@pytest.mark.parametrize(
    ("name", "env_class"),
    [("patrol", BatchPassEnv), ("crossing", BatchPassMovingEnv)],
)
def test_the_receiver_picks_the_scalar_action_on_every_state(name, env_class):
    config = MOVING if name == "crossing" else CONFIG
    env = env_class(N_ENVS, config)
    twins = Twins(name, config, N_ENVS)
    env.reset(seed=30_000)
    twins.reset(np.arange(N_ENVS), np.arange(N_ENVS) + 30_000)
    rng = np.random.default_rng(4)
    episodes = N_ENVS
    for _ in range(STEPS):
        # The receiver's view of each env; the env drives it with its own copy.
        twins.act(env.world.truths(robot=1), world_truth(env.world, robot=1))
        _, _, terminated, truncated, _ = env.step(rng.integers(0, 7, N_ENVS))
        ended = np.flatnonzero(terminated | truncated)
        twins.reset(ended, np.arange(len(ended)) + 30_000 + episodes)
        episodes += len(ended)
    assert twins.states >= MIN_STATES
    assert len(twins.actions) >= 2, twins.actions


@pytest.mark.parametrize("name", ["random_walk", "random_held", "do_nothing"])
def test_the_random_and_idle_controllers_draw_as_the_scalar_ones(name):
    twins = Twins(name, CONFIG, N_ENVS)
    twins.reset(np.arange(N_ENVS), np.arange(N_ENVS) + 40_000)
    for step in range(STEPS):
        twins.act([None] * N_ENVS, None)
        if step % 30 == 29:  # episodes end: fresh seeds, fresh draws
            twins.reset(np.arange(0, N_ENVS, 3), np.arange(0, N_ENVS, 3) + 50_000 + step)
    assert twins.states >= MIN_STATES


def test_the_default_fleet_partner_plays_as_one_controller_per_env():
    envs = [
        BatchFleetEnv(8, CONFIG, role="shooter"),
        BatchFleetEnv(
            8,
            CONFIG,
            role="shooter",
            partner=BehaviorPartners([make_behavior("passer", CONFIG) for _ in range(8)]),
        ),
    ]
    for env in envs:
        env.reset(seed=60_000)
    rng = np.random.default_rng(5)
    for _ in range(150):
        actions = rng.integers(0, 7, 8)
        steps = [env.step(actions) for env in envs]
        np.testing.assert_array_equal(envs[0].world.pose, envs[1].world.pose)
        np.testing.assert_array_equal(steps[0][1], steps[1][1])
    assert envs[0].seeds.tolist() == envs[1].seeds.tolist()


def test_memory_is_declared_as_the_scalar_ones():
    for name in ("shooter", "passer", "patrol", "crossing", "random_walk"):
        scalar = make_behavior(name, MOVING)
        assert batch_behavior(scalar, 2).remembers == remembers(scalar), name


def test_the_batched_hypot_is_math_hypot_bit_for_bit():
    # np.hypot differs from math.hypot in the last bit about once in 200 pairs.
    rng = np.random.default_rng(6)
    x = np.concatenate([rng.normal(0, s, 20_000) for s in (1e-6, 1.0, 5.0)] + [[0, 0, 3, 5e-310]])
    y = np.concatenate([rng.normal(0, s, 20_000) for s in (1e-6, 1.0, 5.0)] + [[0, -2, 0, 1e-310]])
    want = np.array([math.hypot(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])
    assert (np.hypot(x, y) != want).sum() > 100
    np.testing.assert_array_equal(hypot(x, y), want)


def test_the_nested_select_is_numpys_select():
    rng = np.random.default_rng(8)
    masks = [rng.random(300) < p for p in (0.2, 0.5, 0.3)]
    choices = [rng.integers(0, 7, 300), 4, rng.integers(0, 7, 300)]
    for default in (0, rng.integers(0, 7, 300)):
        want = np.select(masks, choices, default)
        got = select(masks, choices, default)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
    floats = select(masks[:2], [-0.8, 1.0], 0.0)
    np.testing.assert_array_equal(floats, np.select(masks[:2], [-0.8, 1.0], 0.0))


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: make_batch_behavior("goalkeeper", CONFIG, 4), "behavior 'goalkeeper'"),
        (lambda: make_batch_behavior("shooter", CONFIG, 0), "n_envs: expected >= 1, got 0"),
        (lambda: batch_behavior(object(), 4), "no batched controller for object"),
        (
            lambda: make_batch_behavior("shooter", CONFIG, 4).act(
                BatchTruth(np.zeros((3, 3)), np.zeros((3, 4)), None, {}), None
            ),
            r"expected a truth row per env asked \(4\), got 3 rows",
        ),
    ],
    ids=["unknown_name", "no_envs", "unknown_class", "truth_rows"],
)
def test_bad_requests_are_refused_with_what_was_wrong(call, message):
    with pytest.raises(ConfigError, match=message):
        call()
