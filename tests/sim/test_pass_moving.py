"""The moving-receiver pass (cvarl/PassMoving-v0): receiver, starts, need of velocity."""

import math

import gymnasium as gym
import numpy as np
import pytest

import cvarl.sim  # noqa: F401  (registers the envs)
from cvarl.shared.errors import ConfigError
from cvarl.sim.batch_check import play_controller
from cvarl.sim.batch_env import BatchPassMovingEnv
from cvarl.sim.behaviors import Crossing, Passer, make_behavior
from cvarl.sim.config import SimConfig
from cvarl.sim.field import Field
from cvarl.sim.world import World

CONFIG = SimConfig().with_receiver("crossing")
FIELD = Field(CONFIG.field)
#: Validation starts (the protocol's validation evaluation range).
VALIDATION_SEED = 10_000_000
STOP = 3


@pytest.fixture(scope="module")
def passer_ends():
    return {
        (kind, passer): play_controller(
            kind, "pass", 150, seed=VALIDATION_SEED, config=CONFIG, controller=passer
        )
        for kind in ("pymunk", "batched")
        for passer in ("passer", "passer_still")
    }


def success(ends):
    return float(np.mean([e == "pass" for e in ends]))


def test_the_moving_task_needs_the_receivers_velocity(passer_ends):
    # Measured on these 150 starts: 89% with the receiver's velocity, 14% assuming it
    # stands still (Pass-v0's patrol: 97-99% either way).
    with_v = success(passer_ends["pymunk", "passer"])
    still = success(passer_ends["pymunk", "passer_still"])
    assert with_v >= 0.8, with_v
    assert still <= 0.35, still
    assert with_v - still >= 0.45, (with_v, still)


def test_the_passer_succeeds_alike_in_both_worlds_on_the_moving_task(passer_ends):
    for passer in ("passer", "passer_still"):
        rates = [success(passer_ends[kind, passer]) for kind in ("pymunk", "batched")]
        assert abs(rates[0] - rates[1]) <= 0.03, (passer, rates)


def test_the_crossing_receiver_stays_inside_the_field_at_its_drawn_speed():
    world = World(CONFIG, n_robots=1)
    receiver = make_behavior("crossing", CONFIG)
    rng = np.random.default_rng(0)
    dt = 1.0 / CONFIG.physics.control_hz
    for seed in range(12):
        x, y = rng.uniform(-3.5, 3.5), rng.uniform(-1.8, 1.8)
        world.reset(robots=[(x, y, rng.uniform(-math.pi, math.pi))], ball=(0.0, 3.0, 0.0, 0.0))
        receiver.reset(seed)
        fraction, _, _ = receiver.drawn
        path, turns, last = 0.0, 0, None
        for _ in range(1500):  # 50 s: several crossings of the field
            pose = world.robot_pose(0)
            action = receiver.act({"pose": pose})
            if last is not None and action != 3 and action != last:
                turns += 1
            last = action if action != 3 else last
            world.step({0: action})
            new = world.robot_pose(0)
            path += math.hypot(new[0] - pose[0], new[1] - pose[1])
            # The footprint's circumradius is 0.30 m: the whole body stays off the walls.
            assert FIELD.inside(new[0], new[1], 0.29), (seed, new)
        speed = path / (1500 * dt)
        assert speed == pytest.approx(fraction * CONFIG.robot.max_speed_mps, abs=0.005)
        assert 0.3 - 0.005 <= speed <= 0.6 + 0.005
        assert turns >= 2, (seed, turns)  # it crossed and came back, more than once


def test_the_batched_crossing_receiver_moves_as_the_single_envs():
    n = 6
    envs = BatchPassMovingEnv(num_envs=n)
    envs.reset(seed=70)
    singles = [gym.make("cvarl/PassMoving-v0") for _ in range(n)]
    for i, env in enumerate(singles):
        env.reset(seed=70 + i)
    alive = np.ones(n, dtype=np.bool_)
    for _ in range(600):
        _, _, terminated, truncated, infos = envs.step(np.full(n, STOP))
        alive &= ~(terminated | truncated)
        for i in np.flatnonzero(alive):
            _, _, term, trunc, info = singles[i].step(STOP)
            assert not (term or trunc)
            np.testing.assert_allclose(infos["other"][i], info["other"], atol=1e-9)
            assert FIELD.inside(info["other"][0], info["other"][1], 0.29)
    assert alive.sum() >= n // 2  # most receivers crossed for 20 s untouched


def test_moving_starts_and_receivers_are_reproducible_per_seed():
    def run(seed):
        env = gym.make("cvarl/PassMoving-v0")
        _, info = env.reset(seed=seed)
        drawn = env.unwrapped.receiver.drawn
        others = [env.step(STOP)[4]["other"] for _ in range(60)]
        return info["pose"], info["other"], info["ball"], drawn, others

    assert run(5) == run(5)
    assert run(5)[1] != run(6)[1]
    speeds = {run(seed)[3][0] for seed in range(20)}
    assert len(speeds) == 20 and all(0.5 <= f <= 1.0 for f in speeds)  # 0.3-0.6 m/s


def test_pass_moving_is_pass_with_the_crossing_receiver_and_pass_stays_the_patrol():
    moving = gym.make("cvarl/PassMoving-v0").unwrapped
    assert isinstance(moving.receiver, Crossing)
    assert moving.config.env.receiver_behavior == "crossing"
    assert gym.make("cvarl/Pass-v0").unwrapped.config.env.receiver_behavior == "patrol"
    passer = make_behavior("passer", moving.config)
    assert isinstance(passer, Passer) and passer.lead_cap_s > 1.0
    still = make_behavior("passer_still", moving.config)
    assert isinstance(still, Passer) and not still.receiver_velocity


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Crossing(FIELD, 0.6, speed_mps=(0.3, 0.9)), r"speed_mps: expected 0 < lo"),
        (lambda: Crossing(FIELD, 0.6, speed_mps=(0.0, 0.3)), r"speed_mps: expected 0 < lo"),
        (lambda: Passer(lead_cap_s=-1.0), r"lead_cap_s: expected >= 0"),
        (lambda: Passer(velocity_window_steps=0), r"velocity_window_steps: expected an int"),
        (lambda: Passer(turn_margin_m=0.3), r"turn_margin_m: expected a field"),
        (lambda: SimConfig().with_receiver("fly"), r"env.receiver_behavior: expected one of"),
    ],
)
def test_bad_settings_say_what_was_expected(build, match):
    with pytest.raises(ConfigError, match=match):
        build()
