"""The batched world against the pymunk world: hand-computed contacts, camera features, API."""

import math

import gymnasium as gym
import numpy as np
import pytest

import cvarl.sim  # noqa: F401  (registers the envs)
from cvarl.shared.errors import ConfigError
from cvarl.sim.batch import COLUMNS, BatchWorld
from cvarl.sim.batch_check import feature_trajectories
from cvarl.sim.batch_env import EVENTS, BatchPassEnv, BatchPassMovingEnv, BatchShootEnv
from cvarl.sim.config import EnvConfig, SimConfig
from cvarl.sim.world import OBJECTS, World

FORWARD, STOP = 0, 3
CONFIG = SimConfig()
DECEL_STEP = CONFIG.ball.rolling_decel_mps2 / CONFIG.physics.control_hz
#: Ball against robot: the product of the two elasticities (chipmunk's rule).
E_ROBOT = CONFIG.ball.elasticity * CONFIG.robot.elasticity
E_WALL = CONFIG.ball.elasticity * 1.0
E_NET = CONFIG.ball.elasticity * 0.1
HALF_L = CONFIG.robot.length_m / 2
R = CONFIG.ball.radius_m


def run_both(robots, ball, actions, steps):
    """Step a pymunk World and a one-world BatchWorld alike; return both and all events."""
    world = World(CONFIG, n_robots=len(robots))
    world.reset(robots=robots, ball=ball)
    batch = BatchWorld(CONFIG, n_worlds=1, n_robots=len(robots))
    batch.reset([0], [robots], [ball])
    events, batch_events = [], []
    for _ in range(steps):
        events.append(world.step(dict(enumerate(actions))))
        e = batch.step(np.array([actions]))
        batch_events.append({k: v[0].copy() for k, v in e._asdict().items()})
    return world, batch, events, batch_events


def assert_same_ball(world, batch, tol=1e-4):
    assert batch.ball[0] == pytest.approx(np.array(world.ball_state()), abs=tol)


def test_head_on_kick_sends_the_ball_at_one_plus_e_times_the_robot_speed():
    # Kinematic robot (infinite mass) at 0.6 m/s into a still ball: v = (1 + e) * 0.6.
    speed = CONFIG.robot.max_speed_mps
    world, batch, events, batch_events = run_both(
        [(0.0, 0.0, 0.0)], (HALF_L + R + 0.002, 0.0, 0.0, 0.0), [FORWARD], 2
    )
    expected = (1 + E_ROBOT) * speed - 2 * DECEL_STEP
    assert world.ball_state()[2] == pytest.approx(expected, abs=1e-6)
    assert batch.ball[0, 2] == pytest.approx(expected, abs=1e-6)
    assert batch.ball[0, 3] == 0.0
    assert_same_ball(world, batch)
    assert events[-1].touches == (0,) and batch_events[-1]["touches"][0]


def test_a_kick_off_the_front_corner_sends_the_ball_along_the_corner_normal():
    # The corner (0.225, 0.2) meets the ball on the diagonal: the normal is at 45 degrees,
    # the robot's normal speed 0.6 cos 45; friction (0.09) turns it a little forward.
    d = (R + 0.001) / math.sqrt(2)
    world, batch, _, _ = run_both(
        [(0.0, 0.0, 0.0)], (HALF_L + d, CONFIG.robot.width_m / 2 + d, 0.0, 0.0), [FORWARD], 3
    )
    vx, vy = batch.ball[0, 2:]
    normal_speed = (1 + E_ROBOT) * CONFIG.robot.max_speed_mps * math.cos(math.pi / 4)
    assert math.hypot(vx, vy) == pytest.approx(normal_speed, rel=0.06)
    assert math.degrees(math.atan2(vy, vx)) == pytest.approx(45.0, abs=3.0)
    assert_same_ball(world, batch)


def test_ball_into_a_wall_rebounds_at_the_wall_restitution_and_is_out():
    hw = CONFIG.field.width_m / 2
    world, batch, events, batch_events = run_both(
        [(-3.0, 0.0, 0.0)], (0.0, hw - 0.3, 0.0, 1.0), [STOP], 12
    )
    # 1 m/s decelerated to the wall (0.2 m away), reflected with e = 0.6, decelerated on.
    assert batch.ball[0, 3] == pytest.approx(-E_WALL * 1.0 + 12 * DECEL_STEP * 0.6, abs=0.02)
    assert batch.ball[0, 3] < 0
    assert any(e.ball_out for e in events) and any(e["ball_out"] for e in batch_events)
    assert [e.ball_out for e in events] == [bool(e["ball_out"]) for e in batch_events]
    assert_same_ball(world, batch)


def test_ball_into_a_post_bounces_off_the_nets_end_head_on():
    # At y = g + 0.05 the ball rolls straight at the end cap of the goal's side net
    # (centre (hl, g + 0.05)): a head-on contact with the net's restitution 0.06.
    g, hl = CONFIG.field.goal_width_m / 2, CONFIG.field.length_m / 2
    world, batch, events, batch_events = run_both(
        [(-3.0, 0.0, 0.0)], (hl - 0.6, g + 0.05, 1.0, 0.0), [STOP], 18
    )
    assert batch.ball[0, 2] < 0
    assert batch.ball[0, 2] == pytest.approx(-E_NET * 1.0, abs=0.015)
    assert batch.ball[0, 3] == pytest.approx(0.0, abs=1e-9)
    assert_same_ball(world, batch)
    assert not any(e.goal or e.ball_out for e in events)
    assert not any(e["goal"] or e["ball_out"] for e in batch_events)


def test_robot_driving_into_the_wall_is_held_back_on_the_same_step_in_both():
    hl = CONFIG.field.length_m / 2
    world, batch, events, batch_events = run_both(
        [(hl - 0.36, 1.5, 0.0)], (0.0, 0.0, 0.0, 0.0), [FORWARD], 8
    )
    blocked = [bool(e.blocked) for e in events]
    assert blocked == [bool(e["blocked"][0]) for e in batch_events]
    assert blocked[0] is False and blocked[-1] is True
    assert batch.pose[0, 0] == pytest.approx(world.robot_pose(0), abs=1e-9)
    # Held back: the body's front stays inside the wall.
    assert batch.pose[0, 0, 0] + HALF_L <= hl


def test_robots_colliding_are_both_put_back():
    world, batch, events, batch_events = run_both(
        [(0.0, 0.0, 0.0), (0.5, 0.0, math.pi)], (2.0, 1.0, 0.0, 0.0), [FORWARD, FORWARD], 3
    )
    assert [e.collisions for e in events] == [
        ((0, 1),) if e["collided"].all() else () for e in batch_events
    ]
    assert any(e.collisions for e in events)
    assert batch.pose[0] == pytest.approx(np.array([world.robot_pose(0), world.robot_pose(1)]))


def random_poses(rng, n):
    """Observer, other robot and ball poses that exercise every branch of the camera."""
    f = World(CONFIG).field
    observer = np.column_stack(
        [
            rng.uniform(-f.half_length_m + 0.3, f.half_length_m - 0.2, n),
            rng.uniform(-f.half_width_m + 0.3, f.half_width_m - 0.3, n),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )
    # The other robot close by and often in view (clipped, cut by the near plane).
    dist, bearing = rng.uniform(0.1, 2.5, n), rng.uniform(-1.0, 1.0, n) + observer[:, 2]
    other = np.column_stack(
        [
            observer[:, 0] + dist * np.cos(bearing),
            observer[:, 1] + dist * np.sin(bearing),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )
    # The ball often just behind the other robot (occluded) or beside it.
    t = rng.uniform(0.3, 1.6, n)
    ball = np.column_stack(
        [
            observer[:, 0] + t * (other[:, 0] - observer[:, 0]) + rng.normal(0, 0.2, n),
            observer[:, 1] + t * (other[:, 1] - observer[:, 1]) + rng.normal(0, 0.2, n),
            np.zeros(n),
            np.zeros(n),
        ]
    )
    return observer, other, ball


def test_camera_features_equal_the_pymunk_worlds_projection_visibility_and_occlusion_included():
    rng = np.random.default_rng(3)
    n = 3000
    observer, other, ball = random_poses(rng, n)
    batch = BatchWorld(CONFIG, n_worlds=n, n_robots=2)
    batch.reset(np.arange(n), np.stack([observer, other], axis=1), ball)
    rows = batch.observe(0).copy()
    world = World(CONFIG, n_robots=2)
    occluded = clipped_goal = cut_robot = 0
    for i in range(n):
        world.reset(robots=[tuple(observer[i]), tuple(other[i])], ball=tuple(ball[i]))
        y = world.observe(0)
        for name in OBJECTS:
            got = rows[i, COLUMNS[name]]
            assert np.isnan(got).all() == np.isnan(y[name]).all(), (i, name)
            np.testing.assert_allclose(got, y[name], atol=1e-9, rtol=0, err_msg=f"{i} {name}")
        cam = world.cameras[0]
        uv = cam.project(ball[i, 0], ball[i, 1], R)
        in_image = uv is not None and -0.5 <= uv[0] <= 639.5 and -0.5 <= uv[1] <= 479.5
        occluded += in_image and np.isnan(y["ball"]).all()
        goal = y["goal"]
        clipped_goal += bool(np.isin(goal, (-0.5, 639.5, 479.5)).any())
        corners = cam._box_corners(*other[i], HALF_L, CONFIG.robot.width_m / 2, 0.4)
        cut_robot += (
            any(p[2] < CONFIG.camera.near_m for p in corners) and not np.isnan(y["robot"]).all()
        )
    # The draw exercised every branch the check is about.
    assert occluded > 50 and clipped_goal > 50 and cut_robot > 20


def test_observe_on_a_subset_leaves_the_other_rows_alone():
    rng = np.random.default_rng(4)
    observer, other, ball = random_poses(rng, 50)
    batch = BatchWorld(CONFIG, n_worlds=50, n_robots=2)
    batch.reset(np.arange(50), np.stack([observer, other], axis=1), ball)
    full = batch.observe(0).copy()
    batch.rows[:] = -1.0
    batch.observe(0, index=np.array([3, 7]))
    np.testing.assert_array_equal(batch.rows[[3, 7]], full[[3, 7]])
    assert (np.delete(batch.rows, [3, 7], axis=0) == -1.0).all()


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda b: b.step(np.full((2, 1), 7)), IndexError, r"action 7: expected 0\.\.6"),
        (lambda b: b.step(np.zeros((3, 1))), ConfigError, r"expected shape \(2, 1\)"),
        (lambda b: b.reset([0], np.zeros((1, 2, 3)), np.zeros((1, 4))), ConfigError, "robots"),
        (lambda b: b.reset([5], np.zeros((1, 1, 3)), np.zeros((1, 4))), ConfigError, r"0\.\.1"),
        (lambda b: b.observe(0, ("ball", "cup")), KeyError, "cup"),
        (lambda b: b.observe(3), IndexError, "robot 3"),
    ],
)
def test_bad_calls_say_what_was_expected(call, error, match):
    batch = BatchWorld(CONFIG, n_worlds=2)
    batch.reset([0, 1], np.zeros((2, 1, 3)), np.zeros((2, 4)))
    with pytest.raises(error, match=match):
        call(batch)


def test_step_before_reset_and_a_partial_first_reset_are_refused():
    batch = BatchWorld(CONFIG, n_worlds=2)
    with pytest.raises(RuntimeError, match="reset"):
        batch.step(np.zeros((2, 1)))
    with pytest.raises(ConfigError, match="first reset must start all 2"):
        batch.reset([0], np.zeros((1, 1, 3)), np.zeros((1, 4)))


# -- the vector envs ------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["Shoot", "Pass", "PassMoving"])
def test_make_vec_builds_the_batched_env_with_its_autoreset_mode(task):
    envs = gym.make_vec(f"cvarl/{task}-v0", num_envs=4, vectorization_mode="vector_entry_point")
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, infos = envs.reset(seed=0)
    assert obs in envs.observation_space
    assert infos["pose"].shape == (4, 3)
    obs, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
    assert obs in envs.observation_space
    assert rewards.shape == terminated.shape == truncated.shape == (4,)
    envs.close()


@pytest.mark.parametrize(
    ("cls", "task"),
    [(BatchShootEnv, "Shoot"), (BatchPassEnv, "Pass"), (BatchPassMovingEnv, "PassMoving")],
)
def test_env_i_seeded_s_starts_as_the_single_env_seeded_s_plus_i(cls, task):
    envs = cls(num_envs=5)
    envs.reset(seed=40)
    single = gym.make(f"cvarl/{task}-v0")
    for i in range(5):
        _, info = single.reset(seed=40 + i)
        assert envs.world.pose[i, 0] == pytest.approx(np.array(info["pose"]), abs=1e-12)
        assert envs.world.ball[i] == pytest.approx(np.array(info["ball"]), abs=1e-12)
        for name, y in single.unwrapped.features().items():
            np.testing.assert_allclose(envs.features()[name][i], y, atol=1e-9)


def test_same_seed_same_actions_same_observations():
    def run():
        envs = BatchPassEnv(num_envs=8)
        obs, _ = envs.reset(seed=5, options={"difficulty": 0.3})
        rng = np.random.default_rng(0)
        out = []
        for _ in range(100):
            obs, r, _, _, infos = envs.step(rng.integers(0, 7, 8))
            out.append((obs["ball"]["features"].copy(), r.copy(), infos["event"].copy()))
        return out

    for a, b in zip(run(), run(), strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_an_ended_episode_is_reset_in_the_same_step_with_its_last_observation_kept():
    envs = BatchShootEnv(num_envs=3, config=SimConfig(env=EnvConfig(max_steps=5)))
    envs.reset(seed=1)
    for _ in range(4):
        _, _, _, truncated, infos = envs.step(np.full(3, STOP))
        assert not truncated.any()
    _, _, terminated, truncated, infos = envs.step(np.full(3, STOP))
    assert truncated.all() and not terminated.any()
    assert [EVENTS[c] for c in infos["event"]] == ["timeout"] * 3
    assert infos["_final_obs"].all()
    assert (infos["step"] == 0).all() and (infos["final_info"]["step"] == 5).all()
    # The new episodes are the single env's next ones, drawn from the same generator.
    single = gym.make("cvarl/Shoot-v0")
    single.reset(seed=1)
    _, info = single.reset()
    assert infos["pose"][0] == pytest.approx(np.array(info["pose"]), abs=1e-12)


def test_difficulty_is_per_env_and_checked():
    envs = BatchShootEnv(num_envs=2)
    envs.reset(seed=0, options={"difficulty": np.array([0.0, 1.0])})
    dist = np.hypot(*(np.array([CONFIG.field.length_m / 2, 0.0]) - envs.world.ball[:, :2]).T)
    assert dist[0] < 0.75 < 1.2 <= dist[1]
    with pytest.raises(ConfigError, match=r"expected 0\.\.1"):
        envs.set_difficulty(1.5)
    with pytest.raises(ConfigError, match=r"shape \(2,\)"):
        envs.set_difficulty(np.zeros(3))
    with pytest.raises(ValueError, match="unknown"):
        envs.reset(options={"level": 1})


@pytest.mark.parametrize("receiver", ["move_to_ball", "random_walk"])
def test_a_scripted_receiver_other_than_the_patrol_plays_as_in_the_single_env(receiver):
    config = SimConfig(env=EnvConfig(receiver_behavior=receiver))
    ref, got = (
        feature_trajectories(kind, "pass", 20, 40, seed=3, config=config)
        for kind in ("pymunk", "batched")
    )
    np.testing.assert_array_equal(np.isnan(ref), np.isnan(got))
    np.testing.assert_allclose(got, ref, atol=1e-6, rtol=0)
