import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cvarl.sim  # noqa: F401  (registers the envs)
from cvarl.sim.behaviors import BEHAVIORS, make_behavior
from cvarl.sim.config import RECEIVER_BEHAVIORS, EnvConfig, SimConfig

ENV_IDS = ["cvarl/Shoot-v0", "cvarl/Pass-v0", "cvarl/PassMoving-v0"]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env(env_id):
    check_env(gym.make(env_id, render_mode="rgb_array").unwrapped, skip_render_check=False)


def _run(env_id, seed, steps):
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for i in range(steps):
        obs, reward, term, trunc, info = env.step(int(rng.integers(7)))
        out.append((obs, reward, info["pose"], info["ball"]))
        if term or trunc:
            obs, _ = env.reset(seed=seed + i + 1)
    return out


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_observations_for_1000_steps(env_id):
    a, b = _run(env_id, 3, 1000), _run(env_id, 3, 1000)
    for (oa, ra, pa, ba), (ob, rb, pb, bb) in zip(a, b, strict=True):
        assert ra == rb and pa == pb and ba == bb
        for name in oa:
            assert oa[name]["visible"] == ob[name]["visible"]
            assert np.array_equal(oa[name]["features"], ob[name]["features"])


def test_features_match_observation_and_use_nan():
    env = gym.make("cvarl/Shoot-v0")
    obs, _ = env.reset(seed=0)
    for _ in range(200):
        feats = env.unwrapped.features()
        for name, o in obs.items():
            if o["visible"]:
                assert np.array_equal(feats[name], o["features"])
            else:
                assert np.isnan(feats[name]).all() and not o["features"].any()
        obs, _, term, trunc, _ = env.step(1)
        if term or trunc:
            break
    assert set(env.unwrapped.features()) == {"ball", "goal", "line"}


def test_difficulty_moves_starts_from_the_goal_outward():
    env = gym.make("cvarl/Shoot-v0").unwrapped
    dist = {}
    for d in (0.0, 1.0):
        xs = []
        for seed in range(30):
            _, info = env.reset(seed=seed, options={"difficulty": d})
            xs.append(info["goal"]["x_m"] - info["ball"][0])
        dist[d] = np.mean(xs)
    assert dist[0.0] < 0.8 < 1.2 < dist[1.0]
    with pytest.raises(ValueError, match="difficulty"):
        env.reset(seed=0, options={"difficulty": 2.0})
    with pytest.raises(ValueError, match="unknown"):
        env.reset(seed=0, options={"speed": 1})


def test_timeout_truncates():
    env = gym.make("cvarl/Shoot-v0", config=SimConfig(env=EnvConfig(max_steps=5)))
    env.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, info = env.step(3)
    assert trunc and not term and info["event"] == "timeout"
    with pytest.raises(RuntimeError, match="call reset"):
        env.unwrapped.step(3)


def test_pass_rewards_follow_events():
    env = gym.make("cvarl/Pass-v0")
    passer = make_behavior("passer")
    seen = {}
    for seed in range(40):
        _, info = env.reset(seed=seed)
        while True:
            _, reward, term, trunc, info = env.step(passer.act(info))
            if term or trunc:
                break
        seen.setdefault(info["event"], set()).add(reward)
    assert seen["pass"] == {1.0}
    assert seen.get("collision", {-0.8}) == {-0.8}
    assert seen.get("ball_out", {0.0}) == {0.0}


def test_a_receiver_driving_into_a_still_ball_is_not_a_pass():
    env = gym.make("cvarl/Pass-v0", config=SimConfig(env=EnvConfig(receiver_behavior="stationary")))
    env.reset(seed=0)
    world = env.unwrapped.world
    rx, ry, heading = world.robot_pose(1)
    # The learner touched the ball earlier; now the ball lies still just ahead of the
    # receiver, which drives into it: its push gives the ball speed, but no pass was made.
    env.unwrapped._touched = True
    ahead = 0.33
    world.set_ball((rx + ahead * math.cos(heading), ry + ahead * math.sin(heading), 0.0, 0.0))
    env.unwrapped.receiver = make_behavior("random_held")
    env.unwrapped.receiver.act = lambda truth: 0  # forward, into the ball
    events, pushed_mps = set(), 0.0
    for _ in range(20):
        _, _, term, trunc, info = env.step(3)  # the learner stops
        events.add(info["event"])
        pushed_mps = max(pushed_mps, math.hypot(*world.ball_state()[2:]))
        if term or trunc:
            break
    assert pushed_mps > 0.2  # the receiver did push the ball
    assert "pass" not in events


def test_a_ball_rolling_at_the_receiver_is_a_pass():
    env = gym.make("cvarl/Pass-v0", config=SimConfig(env=EnvConfig(receiver_behavior="stationary")))
    env.reset(seed=0)
    world = env.unwrapped.world
    rx, ry, heading = world.robot_pose(1)
    env.unwrapped._touched = True  # the learner kicked it
    c, s = math.cos(heading), math.sin(heading)
    world.set_ball((rx + 0.8 * c, ry + 0.8 * s, -0.5 * c, -0.5 * s))  # rolling at it
    for _ in range(60):
        _, reward, term, trunc, info = env.step(3)  # the learner stops
        if term or trunc:
            break
    assert (info["event"], reward) == ("pass", 1.0)


def test_every_receiver_behaviour_is_a_behaviour():
    assert set(RECEIVER_BEHAVIORS) <= set(BEHAVIORS)


def test_collision_gives_minus_0_8():
    env = gym.make("cvarl/Pass-v0", config=SimConfig(env=EnvConfig(receiver_behavior="stationary")))
    for seed in range(20):
        _, info = env.reset(seed=seed)
        mover = make_behavior("move_to_ball")
        # Drive at the receiver: steer at its position as if it were the ball.
        while True:
            ox, oy, _ = info["other"]
            action = mover.act({"pose": info["pose"], "ball": (ox, oy, 0.0, 0.0)})
            _, reward, term, trunc, info = env.step(action)
            if term or trunc:
                break
        if info["event"] == "collision":
            assert reward == -0.8
            return
    pytest.fail("driving at the receiver never collided in 20 episodes")


def test_render_is_the_learner_camera():
    env = gym.make("cvarl/Pass-v0", render_mode="rgb_array")
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    assert gym.make("cvarl/Pass-v0").unwrapped.render() is None
