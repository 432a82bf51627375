"""The robot's own motion since each object was last in view, from its commands."""

import math

import numpy as np
import pytest

from cvarl.offboard.learning.student_views import robot_kinematics
from cvarl.shared.actions import ACTION_NAMES, ACTION_TABLE
from cvarl.shared.ego_motion import FRAMES_CAP, FRAMES_SCALE, EgoMotion, Kinematics
from cvarl.shared.errors import BundleError
from cvarl.sim.config import SimConfig
from cvarl.sim.world import World

#: A drive in the open field: ahead, a left turn, a reverse to the right.
DRIVE = ["forward"] * 10 + ["forward_left"] * 24 + ["backward_right"] * 8


def _in_start_frame(start, pose):
    """The pose's offset (dtheta, dx ahead, dy left) in the frame of ``start``."""
    dx, dy = pose[0] - start[0], pose[1] - start[1]
    c, s = math.cos(start[2]), math.sin(start[2])
    dtheta = math.remainder(pose[2] - start[2], 2 * math.pi)
    return dtheta, dx * c + dy * s, -dx * s + dy * c


def test_the_motion_integrated_from_commands_is_where_the_simulated_robot_went():
    config = SimConfig()
    world = World(config, n_robots=1)
    start = (-1.0, 0.5, 0.3)
    world.reset(robots=[start], ball=(3.5, -2.0, 0.0, 0.0), seed=0)
    ego = EgoMotion(1, robot_kinematics(config))
    ego.features([1])  # out of view from the start
    for name in DRIVE:
        action = ACTION_NAMES.index(name)
        world.step({0: action})
        ego.moved(ACTION_TABLE[action])
    features = ego.features([1 + len(DRIVE)])
    dtheta, dx, dy = _in_start_frame(start, world.truth(0)["pose"])
    assert abs(dtheta) > 1.0 and dx > 0.3  # it went somewhere worth checking
    np.testing.assert_allclose(features[1:4], (dtheta, dx, dy), atol=0.02)
    np.testing.assert_allclose(features[4:], (math.cos(dtheta), math.sin(dtheta)), atol=0.02)


def test_an_object_in_view_is_zeroed_and_the_others_keep_counting():
    ego = EgoMotion(2, Kinematics(step_m=0.02, yaw_step_rad=0.1))
    ego.features([0, 0])
    for _ in range(3):
        ego.moved((1.0, 1.0))
    before = ego.features([3, 200])  # both lost since the start
    assert before[:2] == pytest.approx([3 / FRAMES_SCALE, FRAMES_CAP / FRAMES_SCALE])
    assert before[2] == before[3] == pytest.approx(0.3)  # three left turns of 0.1 rad
    seen = ego.features([0, 201])  # the first back in view
    assert seen[2] == seen[4] == seen[6] == 0.0 and seen[8] == 1.0 and seen[10] == 0.0
    assert seen[3] == pytest.approx(0.3)
    np.testing.assert_array_equal(ego.features([0, 201]), seen)  # asking again changes nothing
    ego.moved((-1.0, 1.0))  # reversing with phi = +1 turns right
    assert ego.features([1, 202])[3] == pytest.approx(0.2)
    ego.reset()
    assert not ego.features([5, 5])[2:8].any()


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"step_m": 0.0, "yaw_step_rad": 0.1}, r"memory\.step_m: expected a finite number > 0"),
        ({"step_m": 0.02, "yaw_step_rad": math.nan}, r"memory\.yaw_step_rad: expected a finite"),
        ({"step_m": "0.02", "yaw_step_rad": 0.1}, r"memory\.step_m: expected a number"),
        ({"step_m": 0.02}, r"bundle\.policy\.mlp\.memory: expected a map of"),
    ],
)
def test_bad_kinematics_are_refused_naming_the_field(fields, match):
    with pytest.raises(BundleError, match=match):
        Kinematics.decode(fields)


def test_the_kinematics_round_trip_through_their_bundle_map():
    kinematics = robot_kinematics(SimConfig())
    assert Kinematics.decode(kinematics.fields()) == kinematics
    assert kinematics.step_m == pytest.approx(0.6 / 30)
