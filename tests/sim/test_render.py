import math

import cv2
import numpy as np
import pytest

from cvarl.sim.camera import COLORS_BGR
from cvarl.sim.render import SimFrameSource
from cvarl.sim.world import World


def mask(frame, name):
    return np.all(frame == np.array(COLORS_BGR[name], dtype=np.uint8), axis=2)


def test_frame_shape_and_colours():
    world = World(n_robots=2)
    world.reset(robots=[(2.0, 0.3, 0.0), (3.2, -0.6, 2.5)], ball=(2.8, 0.0, 0.0, 0.0))
    frame = world.render(0)
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    for name in ("floor", "line", "ball", "goal", "robot", "wall", "sky"):
        assert mask(frame, name).any(), name
    # Every pixel carries one of the documented colours (no anti-aliasing).
    known = np.zeros(frame.shape[:2], dtype=bool)
    for name in COLORS_BGR:
        known |= mask(frame, name)
    assert known.all()


def test_ball_blob_centroid_matches_the_projected_centre():
    rng = np.random.default_rng(7)
    world = World(n_robots=1)
    cam = world.cameras[0]
    checked = 0
    while checked < 100:
        rx, ry, h = rng.uniform(-3, 2.5), rng.uniform(-1.5, 1.5), rng.uniform(-math.pi, math.pi)
        dist, bearing = rng.uniform(0.5, 3.5), rng.uniform(-0.5, 0.5)
        bx, by = rx + dist * math.cos(h + bearing), ry + dist * math.sin(h + bearing)
        if not world.field.inside(bx, by, 0.15):
            continue
        world.reset(robots=[(rx, ry, h)], ball=(bx, by, 0.0, 0.0))
        feats = world.observe(0)["ball"]
        if np.isnan(feats).any():
            continue
        # Fully visible: the whole ellipse inside the image.
        f = cam.to_camera(bx, by, 0.1)[2]
        ax, ay = cam.fx * 0.1 / f, cam.fy * 0.1 / f
        u, v = feats
        if not (ax + 1 < u < 639 - ax and ay + 1 < v < 479 - ay) or ax < 3:
            continue
        red = mask(world.render(0), "ball").astype(np.uint8)
        m = cv2.moments(red, binaryImage=True)
        centroid = (m["m10"] / m["m00"], m["m01"] / m["m00"])
        assert centroid == pytest.approx((u, v), abs=1.0)
        checked += 1


def test_goal_blob_matches_goal_features():
    world = World(n_robots=1)
    world.reset(robots=[(1.5, 0.2, 0.05)], ball=(-3.0, 0.0, 0.0, 0.0))
    feats = world.observe(0)["goal"]
    ys, xs = np.nonzero(mask(world.render(0), "goal"))
    s, d = xs + ys, xs - ys
    corners = [(xs[i], ys[i]) for i in (s.argmin(), d.argmin(), d.argmax(), s.argmax())]
    assert np.ravel(corners) == pytest.approx(feats, abs=1.5)


def test_sim_frame_source_reads_frames_and_features():
    world = World(n_robots=1)
    world.reset(robots=[(1.0, 0.0, 0.0)], ball=(2.0, 0.0, 0.0, 0.0))
    source = SimFrameSource(world, commands=lambda w: {0: 0})
    frame, t1 = source.read()
    _, t2 = source.read()
    assert frame.shape == (480, 640, 3)
    assert t2 - t1 == pytest.approx(1 / 30)
    assert world.robot_pose(0)[0] == pytest.approx(1.0 + 2 * 0.6 / 30)
    assert not np.isnan(source.features()["ball"]).any()
