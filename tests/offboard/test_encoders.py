"""Encoders start every episode clean: nothing seen in the last one leaks into z."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cvarl.offboard.experiments.table2_setup import identify_task
from cvarl.offboard.learning.encoders import NO_ACTION, CvaEncoder, OracleEncoder, RawEncoder
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.canonical_state import NEVER_SEEN, VISIBLE, WARMING_UP
from cvarl.shared.policy import StatePipeline


@pytest.fixture(scope="module")
def shoot_models():
    return identify_task("shoot", n_samples=1500, seed=0)


def _encoders(models):
    objects = models.objects
    return [
        CvaEncoder([models.aic[2][o] for o in objects], width_px=640, leading=[4, 2]),
        RawEncoder(objects, models.mean, models.std, width_px=640, window=1),
    ]


def test_reset_forgets_the_last_episodes_states(shoot_models):
    mean, std = shoot_models.mean, shoot_models.std
    seen = {name: mean[name] + 3.0 * std[name] for name in shoot_models.objects}
    unseen = {name: np.full_like(y, np.nan) for name, y in seen.items()}
    for encoder in _encoders(shoot_models):
        for _ in range(4):  # long enough for every lag to warm up
            obs = encoder.observe(seen, {})
            encoder.push(0, seen)
        assert obs.visibility == (VISIBLE, VISIBLE)
        assert np.abs(obs.z).max() > 0.5
        encoder.reset()
        obs = encoder.observe(unseen, {})
        assert obs.visibility == (NEVER_SEEN, NEVER_SEEN)
        np.testing.assert_array_equal(obs.z, 0.0)


def test_observations_carry_the_action_pushed_before_them(shoot_models):
    seen = {name: shoot_models.mean[name] for name in shoot_models.objects}
    info = {
        "pose": (0.0, 0.0, 0.0),
        "ball": (1.0, 0.0, 0.0, 0.0),
        "goal": {"x_m": 3.0, "y_left_m": 0.5, "y_right_m": -0.5},
    }
    for encoder in [*_encoders(shoot_models), OracleEncoder("shoot")]:
        assert encoder.observe(seen, info).last_action == NO_ACTION
        for action in (5, 2):
            encoder.push(action, seen)
            assert encoder.observe(seen, info).last_action == action
        encoder.reset()
        assert encoder.observe(seen, info).last_action == NO_ACTION


def test_frames_unseen_count_from_the_last_sighting(shoot_models):
    seen = {name: shoot_models.mean[name] for name in shoot_models.objects}
    ball_gone = {**seen, "ball": np.full_like(seen["ball"], np.nan)}
    for encoder in _encoders(shoot_models):
        counts = []
        for ys in (ball_gone, seen, ball_gone, ball_gone, ball_gone, seen):
            counts.append(encoder.observe(ys, {}).frames_unseen)
            encoder.push(0, ys)
        assert counts == [(1, 0), (0, 0), (1, 0), (2, 0), (3, 0), (0, 0)]
        encoder.reset()
        assert encoder.observe(ball_gone, {}).frames_unseen == (1, 0)


def test_the_current_frame_state_is_mu_next_one_frame_sooner(shoot_models):
    estimators = [shoot_models.aic[2][o] for o in shoot_models.objects]
    with pytest.raises(ValueError, match="current_frame needs leading"):
        CvaEncoder(estimators, width_px=640, current_frame=True)
    encoder = CvaEncoder(estimators, width_px=640, leading=[4, 2], current_frame=True)
    paper = CvaEncoder(estimators, width_px=640, leading=[4, 2])
    reference = StatePipeline(estimators)
    rng = np.random.default_rng(3)
    lag = max(est.l for est in estimators)
    for t in range(lag + 2):
        ys = {
            name: shoot_models.mean[name] + rng.normal(size=shoot_models.mean[name].size)
            for name in shoot_models.objects
        }
        obs = encoder.observe(ys, {})
        expected = [obj.mu_next(ys[obj.est.object]) for obj in reference.objects]
        codes = tuple(VISIBLE if mu is not None else WARMING_UP for mu in expected)
        assert obs.visibility == codes
        if t >= lag - 1:  # one frame before the paper's mu(t) is defined
            assert codes == (VISIBLE, VISIBLE)
            np.testing.assert_allclose(obs.z, np.concatenate([expected[0][:4], expected[1][:2]]))
        assert paper.observe(ys, {}).visibility[0] == (VISIBLE if t >= lag else WARMING_UP)
        for each in (encoder, paper):
            each.push(1, ys)
        reference.push(ACTION_TABLE[1], ys)


def test_the_oracle_gives_the_receivers_position_and_velocity_in_the_robot_frame():
    encoder = OracleEncoder("pass", control_hz=10.0)
    assert encoder.dims == (2, 2, 2, 2)
    # The robot at (1, 1) faces +y: its forward axis is world +y, its left is world -x.
    pose = (1.0, 1.0, math.pi / 2)
    ball = (1.0, 1.5, 0.1, 0.0)  # 0.5 m ahead, rolling to the robot's right at 0.1 m/s
    first = encoder.observe({}, {"pose": pose, "ball": ball, "other": (1.0, 4.0, 0.0)})
    # The receiver 3 m ahead, not yet seen moving; then 0.02 m to world +x in 0.1 s:
    # 0.2 m/s to the robot's right.
    np.testing.assert_allclose(first.z, [0.5, 0.0, 0.0, -0.2, 1.0, 0.0, 0.0, 0.0], atol=1e-12)
    first_key = first.key
    encoder.push(0, {})
    moved_info = {"pose": pose, "ball": ball, "other": (1.02, 4.0, 0.0)}
    moved = encoder.observe({}, moved_info)
    np.testing.assert_allclose(moved.z[6:], [0.0, -0.4], atol=1e-12)
    assert moved.key != first_key  # -0.4 crosses the key's bin edge at -1/3
    # Observing the same step again gives the same velocity: the step ends at push.
    np.testing.assert_allclose(encoder.observe({}, moved_info).z[6:], [0.0, -0.4], atol=1e-12)
    assert moved.visibility == (VISIBLE,) * 4
    encoder.reset()
    again = encoder.observe({}, {"pose": pose, "ball": ball, "other": (1.02, 4.0, 0.0)})
    np.testing.assert_allclose(again.z[6:], 0.0)


def test_the_oracles_key_follows_a_third_of_each_unit():
    encoder = OracleEncoder("shoot")
    goal = {"x_m": 3.0, "y_left_m": 0.5, "y_right_m": -0.5}
    keys = [
        encoder.observe(
            {}, {"pose": (0.0, 0.0, 0.0), "ball": (1.0, side, 0.0, 0.0), "goal": goal}
        ).key
        for side in (0.0, 0.3, 0.4)
    ]
    assert keys[0] == keys[1] != keys[2]  # the ball's lateral bin edge is at 1/3 m
