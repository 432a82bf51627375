import hashlib
import itertools
import math

import numpy as np
import pytest

from cvarl.shared.errors import ConfigError
from cvarl.sim.config import CameraConfig, PhysicsConfig, SimConfig
from cvarl.sim.world import World

STOP, FORWARD = 3, 0


def ball_world(ball, robots=((-3.0, 0.0, 0.0),), **physics):
    world = World(SimConfig(physics=PhysicsConfig(**physics)), n_robots=len(robots))
    world.reset(robots=list(robots), ball=ball, seed=0)
    return world


def test_free_ball_decelerates_monotonically_and_stops():
    world = ball_world((0.0, 0.0, 0.4, 0.15))
    speeds = []
    for _ in range(400):
        world.step({})
        speeds.append(math.hypot(*world.ball_state()[2:]))
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(speeds))
    assert speeds[-1] == 0.0
    x, y = world.ball_state()[:2]
    # Constant deceleration 0.05 m/s^2 from 0.427 m/s: about v^2 / 2a = 1.8 m travelled.
    assert math.hypot(x, y) == pytest.approx(0.427**2 / (2 * 0.05), rel=0.05)


def test_ball_through_the_goal_mouth_scores_exactly_once():
    world = ball_world((3.5, 0.2, 1.0, 0.0))
    goals = [world.step({}).goal for _ in range(120)]
    assert sum(goals) == 1
    assert world.ball_state()[0] > world.field.half_length_m


def test_pushed_ball_scores_once():
    world = ball_world((3.3, 0.0, 0.0, 0.0), robots=[(2.9, 0.0, 0.0)])
    events = [world.step({0: FORWARD}) for _ in range(150)]
    assert sum(e.goal for e in events) == 1
    assert any(0 in e.touches for e in events)


@pytest.mark.parametrize("angle_deg", range(0, 360, 15))
def test_nothing_tunnels_through_a_wall_at_top_speed(angle_deg):
    a = math.radians(angle_deg)
    world = ball_world((0.5, 0.3, 3.0 * math.cos(a), 3.0 * math.sin(a)), ball_out_on_wall=False)
    f = world.field
    for _ in range(200):
        world.step({})
        x, y = world.ball_state()[:2]
        in_goal = x > f.half_length_m - 0.2 and abs(y) < f.goal_half_width_m
        assert in_goal or f.inside(x, y, 0.05), (x, y)
        assert x < f.half_length_m + f.config.goal_depth_m


def test_ball_out_when_touching_a_wall():
    world = ball_world((0.0, 1.5, 0.0, 1.0))
    assert any(world.step({}).ball_out for _ in range(60))


def test_ball_placed_outside_is_put_back():
    world = ball_world((0.0, 3.0, 0.0, 0.5), ball_out_on_wall=False)
    world.step({})
    x, y = world.ball_state()[:2]
    assert world.field.inside(x, y, 0.1 - 1e-9) and world.ball_state()[2:] == (0.0, 0.0)


def test_robot_is_held_by_the_wall():
    world = ball_world((0.0, 0.0, 0.0, 0.0), robots=[(-3.5, 0.0, math.pi)])
    blocked = [world.step({0: FORWARD}).blocked for _ in range(60)]
    assert any(blocked)
    x, _, _ = world.robot_pose(0)
    assert x - 0.225 >= -world.field.half_length_m - 1e-9


def test_robots_collide_and_are_put_back():
    world = ball_world((0.0, 2.0, 0.0, 0.0), robots=[(-1.0, 0.0, 0.0), (0.0, 0.0, math.pi)])
    events = [world.step({0: FORWARD, 1: FORWARD}) for _ in range(60)]
    assert any((0, 1) in e.collisions for e in events)
    (x0, *_), (x1, *_) = world.robot_pose(0), world.robot_pose(1)
    assert x1 - x0 >= 0.45 - 1e-6


def test_actions_move_as_the_table_says():
    world = ball_world((0.0, 2.0, 0.0, 0.0), robots=[(0.0, 0.0, 0.0)])
    for _ in range(30):
        world.step({0: FORWARD})
    x, y, _ = world.robot_pose(0)
    assert x == pytest.approx(0.6, rel=1e-6) and y == pytest.approx(0.0, abs=1e-9)
    for _ in range(15):
        world.step({0: 1})  # forward-left turns counter-clockwise
    turned = world.robot_pose(0)
    # 4-wheel steering: yaw rate 2 v tan(30 deg) / 0.35 m for 0.5 s.
    assert turned[2] == pytest.approx(2 * 0.6 * math.tan(math.radians(30)) / 0.35 * 0.5)
    for _ in range(10):
        world.step({0: STOP})
    assert world.robot_pose(0) == pytest.approx(turned)
    for _ in range(15):
        world.step({0: 6})  # backward-right turns counter-clockwise too
    assert world.robot_pose(0)[2] > turned[2] + 0.5


def _trajectory_hash(world, steps, seed):
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    for _ in range(steps):
        world.step({0: int(rng.integers(7)), 1: int(rng.integers(7))})
        h.update(np.array([*world.robot_pose(0), *world.robot_pose(1), *world.ball_state()]))
        for v in world.observe(0).values():
            h.update(v.tobytes())
    return h.hexdigest()


START = {"robots": [(1.0, 0.0, 0.0), (2.5, 0.5, 3.0)], "ball": (2.0, 0.1, 0.2, -0.1)}


def test_determinism_over_1000_steps():
    hashes = []
    for _ in range(2):
        world = World(n_robots=2)
        world.reset(seed=5, **START)
        hashes.append(_trajectory_hash(world, 1000, seed=9))
    assert hashes[0] == hashes[1]


def test_reset_does_not_inherit_the_previous_episode():
    fresh = World(n_robots=2)
    fresh.reset(seed=5, **START)
    expected = _trajectory_hash(fresh, 300, seed=9)
    used = World(n_robots=2)
    used.reset(seed=1, robots=[(0.0, 0.0, 0.0), (0.8, 0.0, 3.1)], ball=(0.4, 0.0, 1.0, 0.0))
    _trajectory_hash(used, 300, seed=3)  # contacts, pushes, impulses cached
    used.reset(seed=5, **START)
    assert _trajectory_hash(used, 300, seed=9) == expected


def test_per_robot_cameras_and_observe_layout():
    world = World(n_robots=2, cameras=[CameraConfig(), CameraConfig(tilt_down_rad=0.3)])
    world.reset(seed=0, robots=[(1.0, 0.0, 0.0), (3.0, 0.3, math.pi)], ball=(2.0, 0.0, 0, 0))
    y0, y1 = world.observe(0), world.observe(1)
    assert {k: v.shape for k, v in y0.items()} == {
        "ball": (2,),
        "goal": (8,),
        "line": (4,),
        "robot": (3,),
    }
    assert np.isnan(y1["goal"]).all()  # robot 1 faces away from the goal
    assert not np.isnan(y0["robot"]).any() and not np.isnan(y1["robot"]).any()
    assert world.truth(1)["other"] == world.robot_pose(0)


def test_noise_is_seeded():
    config = SimConfig(camera=CameraConfig(noise_px=2.0))
    a, b = World(config, n_robots=1), World(config, n_robots=1)
    for w in (a, b):
        w.reset(seed=3, robots=[(1.0, 0.0, 0.0)], ball=(2.0, 0.0, 0.0, 0.0))
    ya, yb = a.observe(0), b.observe(0)
    assert np.array_equal(ya["ball"], yb["ball"])
    clean = World(n_robots=1)
    clean.reset(robots=[(1.0, 0.0, 0.0)], ball=(2.0, 0.0, 0.0, 0.0))
    assert not np.array_equal(ya["ball"], clean.observe(0)["ball"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_robots": 0}, "n_robots: expected >= 1"),
        ({"n_robots": 2, "cameras": [CameraConfig()]}, "one camera config per robot"),
    ],
)
def test_world_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        World(**kwargs)


@pytest.mark.parametrize(
    ("robots", "ball", "match"),
    [
        ([(0.0, math.nan, 0.0)], (0.0, 0.0, 0.0, 0.0), "must be finite"),
        ([(0.0, 0.0, 0.0)], (math.inf, 0.0, 0.0, 0.0), "must be finite"),
        ([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], (2.0, 0.0, 0.0, 0.0), "expected 1 poses"),
    ],
)
def test_reset_rejects_bad_starts(robots, ball, match):
    with pytest.raises(ConfigError, match=match):
        World(n_robots=1).reset(robots=robots, ball=ball)


def test_step_errors():
    world = World(n_robots=1)
    with pytest.raises(RuntimeError, match="call reset"):
        world.step({})
    world.reset(robots=[(0.0, 0.0, 0.0)], ball=(1.0, 0.0, 0.0, 0.0))
    with pytest.raises(IndexError, match="action 9"):
        world.step({0: 9})
    with pytest.raises(IndexError, match="robot id 4"):
        world.step({4: 0})
