import math

import cv2
import numpy as np
import pytest

from cvarl.onboard.blobs import BlobExtractor, BlobsConfig, ColorConfig
from cvarl.shared.errors import ConfigError

W, H = 640, 480
GREEN, WHITE, RED, BLUE, YELLOW = (
    (0, 160, 0),
    (255, 255, 255),
    (0, 0, 255),
    (255, 0, 0),
    (0, 255, 255),
)
SHIFT = 4


def canvas():
    img = np.empty((H, W, 3), np.uint8)
    img[:] = GREEN
    return img


def fill(img, pts, color):
    cv2.fillPoly(img, [np.round(np.asarray(pts) * 16).astype(np.int32)], color, cv2.LINE_8, SHIFT)


def ellipse(img, centre, axes, color=RED):
    c = tuple(round(v * 16) for v in centre)
    a = tuple(round(v * 16) for v in axes)
    cv2.ellipse(img, c, a, 0, 0, 360, color, -1, cv2.LINE_8, SHIFT)


@pytest.fixture(scope="module")
def extractor():
    return BlobExtractor(BlobsConfig(), width_px=W, height_px=H)


def test_nothing_visible_on_empty_field(extractor):
    feats = extractor.extract(canvas())
    assert set(feats) == {"ball", "goal", "line", "robot"}
    for name, y in feats.items():
        assert np.isnan(y).all(), name
    assert feats["goal"].shape == (8,) and feats["robot"].shape == (3,)


@pytest.mark.parametrize("seed", range(20))
def test_ball_centre_on_drawn_frames(extractor, seed):
    rng = np.random.default_rng(seed)
    centre = (rng.uniform(20, W - 20), rng.uniform(20, H - 20))
    r = rng.uniform(3, 40)
    img = canvas()
    ellipse(img, centre, (r, r * 0.86))
    got = extractor.extract(img)["ball"]
    np.testing.assert_allclose(got, centre, atol=0.5)


def test_ball_clipped_by_border_and_centre_outside():
    extractor = BlobExtractor(BlobsConfig(), width_px=W, height_px=H)
    img = canvas()
    ellipse(img, (10.3, 200.7), (30, 26))
    np.testing.assert_allclose(extractor.extract(img)["ball"], (10.3, 200.7), atol=1.0)
    img = canvas()
    ellipse(img, (-8.0, 200.0), (30, 26))
    assert np.isnan(extractor.extract(img)["ball"]).all()


@pytest.mark.parametrize("seed", range(20))
def test_goal_corners_on_drawn_quads(extractor, seed):
    rng = np.random.default_rng(seed)
    x0, y0 = rng.uniform(40, 300), rng.uniform(30, 150)
    w, h = rng.uniform(60, 250), rng.uniform(30, 120)
    skew = rng.uniform(-15, 15)
    ul, bl = (x0, y0), (x0 + skew, y0 + h)
    ur, br = (x0 + w, y0 + rng.uniform(-8, 8)), (x0 + w - skew, y0 + h + rng.uniform(-8, 8))
    img = canvas()
    fill(img, [ul, bl, br, ur], BLUE)
    got = extractor.extract(img)["goal"]
    np.testing.assert_allclose(got, [*ul, *bl, *ur, *br], atol=1.5)


def test_line_end_points_and_robot_box(extractor):
    img = canvas()
    cv2.line(img, (100, 300), (500, 260), WHITE, 3)
    fill(img, [(300, 100), (380, 100), (380, 160), (300, 160)], YELLOW)
    feats = extractor.extract(img)
    np.testing.assert_allclose(feats["line"], [100, 300, 500, 260], atol=2.0)
    np.testing.assert_allclose(feats["robot"], [340, 81, 61], atol=1.0)


def test_small_specks_are_not_objects(extractor):
    img = canvas()
    img[100, 100] = RED
    img[200:202, 300:302] = BLUE
    feats = extractor.extract(img)
    assert np.isnan(feats["ball"]).all() and np.isnan(feats["goal"]).all()


def test_wrong_frame_shape(extractor):
    with pytest.raises(ValueError, match="expected a"):
        extractor.extract(np.zeros((240, 320, 3), np.uint8))


@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(kind="cat", hsv_min=(0, 0, 0), hsv_max=(1, 1, 1)), "kind"),
        (dict(kind="ball", hsv_min=(0, 0, 0), hsv_max=(180, 1, 1)), "hsv_max"),
        (dict(kind="ball", hsv_min=(0, 9, 0), hsv_max=(5, 1, 1)), "must not exceed"),
        (dict(kind="ball", hsv_min=(0, 0, 0), hsv_max=(5, 9, 9), min_area_px=0), "min_area_px"),
    ],
)
def test_color_config_errors(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        ColorConfig(**kwargs)


def test_blobs_config_errors():
    with pytest.raises(ConfigError, match="unknown object"):
        BlobsConfig(objects=("ball", "cat"))
    with pytest.raises(ConfigError, match="detect_scale"):
        BlobsConfig(detect_scale=3)


# -- on frames rendered by the simulator ----------------------------------------------------

world_mod = pytest.importorskip("cvarl.sim.world")


def sim_poses(n, seed):
    """Learner in the field facing the goal within +-0.35 rad (the shooting task's view)."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x, y = rng.uniform(-3.0, 3.2), rng.uniform(-1.8, 1.8)
        heading = math.atan2(-y, 4.11 - x) + rng.uniform(-0.35, 0.35)
        yield x, y, heading, rng


def test_sim_ball_and_goal_match_projected_truth():
    world = world_mod.World(n_robots=2)
    ex = BlobExtractor(BlobsConfig(), width_px=640, height_px=480)
    ball_errors, goal_errors = [], []
    for x, y, h, rng in sim_poses(100, seed=7):
        # The other robot stands behind the learner (out of view): nothing occludes.
        behind = (x - 1.0 * math.cos(h), y - 1.0 * math.sin(h))
        # Bearing within +-0.45 rad of the 0.58 rad half field of view: the ball is whole.
        d, side = rng.uniform(0.4, 6.0), rng.uniform(-0.45, 0.45)
        in_view = (x + d * math.cos(h + side), y + d * math.sin(h + side), 0.0, 0.0)
        out_of_view = (x - 0.6 * math.cos(h), y - 0.6 * math.sin(h), 0.0, 0.0)
        for ball, name, errors in (
            (in_view, "ball", ball_errors),
            (out_of_view, "goal", goal_errors),
        ):
            # Goal corners are checked with the ball out of view (it may cover the goal).
            world.reset(robots=[(x, y, h), (*behind, 0.0)], ball=ball)
            truth, got = world.observe(0), ex.extract(world.render(0))
            assert np.isnan(truth[name]).any() == np.isnan(got[name]).any(), (name, x, y, h)
            if not np.isnan(truth[name]).any():
                errors.append(np.abs(got[name] - truth[name]).max())
    assert len(ball_errors) >= 60 and len(goal_errors) >= 90
    assert max(ball_errors) <= 1.5, sorted(ball_errors)[-5:]
    assert max(goal_errors) <= 3.0, sorted(goal_errors)[-5:]


def test_sim_not_visible_objects_reported():
    world = world_mod.World(n_robots=2)
    ex = BlobExtractor(BlobsConfig(), width_px=640, height_px=480)
    # Facing away from the goal, ball behind: neither is visible.
    world.reset(robots=[(0.0, 0.0, math.pi), (2.0, 1.5, 0.0)], ball=(1.0, 0.0, 0.0, 0.0))
    truth, got = world.observe(0), ex.extract(world.render(0))
    for name in ("ball", "goal", "robot"):
        assert np.isnan(truth[name]).all() and np.isnan(got[name]).all(), name
