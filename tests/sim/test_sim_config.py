import pytest

from cvarl.shared.config import load_toml
from cvarl.shared.errors import ConfigError
from cvarl.sim.config import (
    BallConfig,
    CameraConfig,
    EnvConfig,
    FieldConfig,
    PhysicsConfig,
    ShootStarts,
    SimConfig,
    interpolate_starts,
)


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: FieldConfig(length_m=0), "field.length_m: expected > 0"),
        (lambda: FieldConfig(goal_width_m=4.5), "field.goal_width_m"),
        (lambda: FieldConfig(observed_line=5), "field.observed_line: expected 0..1"),
        (lambda: FieldConfig(length_m=6.0), r"field.lines_m\[0\].*leaves the 6.0 x 4.575 m"),
        (lambda: BallConfig(elasticity=1.5), "ball.elasticity"),
        (lambda: CameraConfig(hfov_rad=4.0), "camera.hfov_rad"),
        (lambda: PhysicsConfig(substeps=0), "physics.substeps"),
        (lambda: EnvConfig(max_steps=0), "env.max_steps"),
        (lambda: EnvConfig(receiver_behavior="fly"), "env.receiver_behavior"),
        (lambda: ShootStarts(ball_speed_mps=(0.3, 0.1)), "starts.shoot.ball_speed_mps"),
        (lambda: interpolate_starts(ShootStarts(), ShootStarts(), 1.5), "difficulty"),
    ],
)
def test_invalid_values_name_the_key(build, match):
    with pytest.raises(ConfigError, match=match):
        build()


def test_toml_round_trip_and_unknown_keys(tmp_path):
    path = tmp_path / "sim.toml"
    path.write_text(
        "[camera]\ntilt_down_rad = 0.4\n[field]\nlines_m = [[0.0, -1.0, 0.0, 1.0]]\n"
        "[starts.shoot_default]\nball_speed_mps = [0.0, 0.1]\n"
    )
    config = load_toml(path, SimConfig)
    assert config.camera.tilt_down_rad == 0.4
    assert config.field.lines_m == ((0.0, -1.0, 0.0, 1.0),)
    assert config.starts.shoot_default.ball_speed_mps == (0.0, 0.1)
    path.write_text("[camera]\ntilt = 0.4\n")
    with pytest.raises(ConfigError, match=r"camera\.tilt"):
        load_toml(path, SimConfig)


def test_interpolation_is_field_by_field():
    easy, hard = ShootStarts(ball_distance_m=(0.5, 0.7)), ShootStarts(ball_distance_m=(1.5, 2.7))
    mid = interpolate_starts(easy, hard, 0.5)
    assert mid.ball_distance_m == pytest.approx((1.0, 1.7))
    assert interpolate_starts(easy, hard, 0.0) == easy
