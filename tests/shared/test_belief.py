"""The robot's belief of the ball and the goal, from its camera's geometry and its motion."""

import math

import numpy as np
import pytest

from cvarl.offboard.learning.student_views import belief_model
from cvarl.shared.belief import BELIEF_FEATURES, Belief, BeliefModel, CameraGeometry
from cvarl.shared.errors import BundleError
from cvarl.sim.camera import Camera
from cvarl.sim.config import SimConfig
from cvarl.sim.field import Field
from cvarl.sim.world import World, features_to_arrays

CONFIG = SimConfig()
MODEL = belief_model(CONFIG)
NOT_SEEN = np.full(2, np.nan), np.full(8, np.nan)


def _relative(pose, x, y):
    dx, dy = x - pose[0], y - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return dx * c + dy * s, -dx * s + dy * c


@pytest.mark.parametrize("offset_m", [0.0, 0.12])
def test_a_pixel_goes_back_to_the_floor_point_the_camera_projected(offset_m):
    camera_config = CONFIG.camera.__class__(offset_m=offset_m)
    camera = Camera(camera_config, Field(CONFIG.field))
    camera.set_pose(0.0, 0.0, 0.0)  # the robot's frame is the world's
    geometry = CameraGeometry(
        camera_config.width_px,
        camera_config.height_px,
        camera_config.hfov_rad,
        camera_config.vfov_rad,
        camera_config.tilt_down_rad,
        camera_config.height_m,
        offset_m,
    )
    for ahead, left, z in [(1.0, 0.0, 0.1), (2.5, -0.7, 0.0), (0.9, 0.3, 0.1), (4.0, 1.2, 0.0)]:
        u, v = camera.project(ahead, left, z)
        assert geometry.ground(u, v, z) == pytest.approx((ahead, left), abs=1e-9)
    assert geometry.ground(camera_config.width_px / 2, 0.0, 0.0) is None  # above the horizon


def test_while_in_view_the_belief_is_where_the_ball_and_goal_are():
    world = World(CONFIG, n_robots=1)
    pose = (1.0, -0.4, 0.2)
    world.reset(robots=[pose], ball=(2.2, -0.1, 0.0, 0.0), seed=0)
    ys = features_to_arrays(world.observe_tuples(0, ("ball", "goal")))
    features = Belief(MODEL).observe(ys["ball"], ys["goal"])
    assert features.shape == (BELIEF_FEATURES,)
    assert features[:2] == pytest.approx(_relative(pose, 2.2, -0.1), abs=1e-9)
    goal = world.truth(0)["goal"]
    centre = _relative(pose, goal["x_m"], 0.5 * (goal["y_left_m"] + goal["y_right_m"]))
    assert features[6:8] == pytest.approx(centre, abs=1e-9)
    assert features[5] == features[10] == 1.0 and features[4] == 0.0


def test_a_ball_out_of_view_rolls_on_from_its_sightings():
    geometry = MODEL.camera
    camera = Camera(CONFIG.camera, Field(CONFIG.field))
    belief = Belief(MODEL)
    dt, decel = MODEL.frame_s, MODEL.ball_decel_mps2
    for frame in range(2):  # two sightings 1 frame apart: 0.3 m/s straight ahead
        u, v = camera.project(1.0 + 0.3 * dt * frame, 0.0, CONFIG.ball.radius_m)
        belief.observe(np.array([u, v]), NOT_SEEN[1])
        belief.moved((0.0, 0.0))
    assert geometry.ground(u, v, CONFIG.ball.radius_m)[0] == pytest.approx(1.0 + 0.3 * dt)
    for _ in range(29):
        belief.moved((0.0, 0.0))
    features = belief.observe(*NOT_SEEN)
    t, speed = 30 * dt, 0.15  # the first estimate is halved towards the prior 0
    assert features[0] == pytest.approx(1.0 + 0.3 * dt + speed * t - 0.5 * decel * t * t)
    assert features[2] == pytest.approx(speed - decel * t)
    assert features[4] == pytest.approx(t)


def test_the_belief_moves_with_the_robot():
    camera = Camera(CONFIG.camera, Field(CONFIG.field))
    belief = Belief(MODEL)
    u, v = camera.project(1.0, 0.0, CONFIG.ball.radius_m)
    belief.observe(np.array([u, v]), NOT_SEEN[1])
    for _ in range(10):  # forward 10 frames at top speed, the ball still
        belief.moved((1.0, 0.0))
    features = belief.observe(*NOT_SEEN)
    assert features[0] == pytest.approx(1.0 - 10 * MODEL.kinematics.step_m)
    assert belief.observe(*NOT_SEEN)[6:] == pytest.approx([0.0] * 5)  # no goal seen yet


def test_the_model_round_trips_and_bad_maps_are_refused_naming_the_field():
    assert BeliefModel.decode(MODEL.fields()) == MODEL
    bad = MODEL.fields() | {"frame_s": -1.0}
    with pytest.raises(BundleError, match=r"belief\.frame_s: expected a finite number > 0"):
        BeliefModel.decode(bad)
    camera = MODEL.fields()["camera"] | {"height_m": 0}
    with pytest.raises(BundleError, match=r"belief\.camera\.height_m: expected a finite"):
        BeliefModel.decode(MODEL.fields() | {"camera": camera})
    with pytest.raises(BundleError, match=r"bundle\.policy\.mlp\.belief: expected a map"):
        BeliefModel.decode({"camera": {}})
