import numpy as np
import pytest

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.sim.camera import Camera
from cvarl.sim.collect import Collected, collect
from cvarl.sim.config import SimConfig
from cvarl.sim.field import Field


@pytest.fixture(scope="module")
def data():
    return collect(3000, seed=1, other="move_to_ball", hold_steps=(2, 8))


def test_shapes_and_layout(data):
    n = 3000
    assert data.u.shape == (n, 2) and data.u.dtype == np.float64
    assert {k: v.shape for k, v in data.y.items()} == {
        "ball": (n, 2),
        "goal": (n, 8),
        "line": (n, 4),
        "robot": (n, 3),
    }
    assert np.array_equal(data.u, np.asarray(ACTION_TABLE, dtype=float)[data.actions])
    assert data.truth["pose"].shape == (n, 3) and data.truth["other"].shape == (n, 3)
    # NaN rows are whole rows.
    for y in data.y.values():
        assert np.array_equal(np.isnan(y).any(axis=1), np.isnan(y).all(axis=1))


def test_episodes_are_contiguous_and_reset(data):
    ep = data.episode
    assert ep[0] == 0 and np.all(np.diff(ep) >= 0) and np.all(np.diff(ep) <= 1)
    assert ep[-1] >= 3000 // SimConfig().collect.episode_steps - 1


def test_row_t_pairs_the_action_with_what_was_seen_before_it(data):
    # y(t) is the projection of the true state at t; the pose at t + 1 follows u(t).
    cam = Camera(SimConfig().camera, Field(SimConfig().field))
    for t in range(0, 3000, 97):
        cam.set_pose(*data.truth["pose"][t])
        bx, by = data.truth["ball"][t][:2]
        ox, oy, oh = data.truth["other"][t]
        expected = cam.ball(bx, by, 0.1, (ox, oy, oh, 0.225, 0.2, 0.4))
        if expected is None:
            assert np.isnan(data.y["ball"][t]).all()
        else:
            assert data.y["ball"][t] == pytest.approx(expected)
    same = data.episode[1:] == data.episode[:-1]
    moved = np.hypot(*(data.truth["pose"][1:, :2] - data.truth["pose"][:-1, :2]).T)
    stop = data.actions[:-1] == 3
    assert np.all(moved[same & stop] < 1e-9)
    assert np.mean(moved[same & ~stop] > 0) > 0.9  # all but steps blocked by a wall


def test_ball_keeps_moving_and_objects_are_seen(data):
    speed = np.hypot(data.truth["ball"][:, 2], data.truth["ball"][:, 3])
    assert np.mean(speed > 0) > 0.7
    for name, y in data.y.items():
        assert np.mean(~np.isnan(y[:, 0])) > 0.1, name


def test_seeded_and_round_trips(tmp_path, data):
    again = collect(3000, seed=1, other="move_to_ball", hold_steps=(2, 8))
    assert np.array_equal(again.actions, data.actions)
    assert np.array_equal(again.y["ball"], data.y["ball"], equal_nan=True)
    path = tmp_path / "run.npz"
    data.save(path)
    loaded = Collected.load(path)
    assert np.array_equal(loaded.u, data.u) and set(loaded.y) == set(data.y)
    assert np.array_equal(loaded.truth["other"], data.truth["other"], equal_nan=True)


def test_without_another_robot():
    data = collect(200, seed=0, other=None)
    assert set(data.y) == {"ball", "goal", "line"}
    assert np.isnan(data.truth["other"]).all()
    with pytest.raises(ConfigError, match="'robot' needs other"):
        collect(10, seed=0, other=None, objects=("robot",))
    with pytest.raises(ConfigError, match="n_steps"):
        collect(0, seed=0)
