import math

import pytest

from cvarl.sim.camera import Camera, clip_polygon_to_rect, convex_hull
from cvarl.sim.config import CameraConfig, FieldConfig
from cvarl.sim.field import Field

CFG = CameraConfig()
FIELD = Field(FieldConfig())


def camera_at(x=0.0, y=0.0, heading=0.0, **kw):
    cam = Camera(CameraConfig(**kw) if kw else CFG, FIELD)
    cam.set_pose(x, y, heading)
    return cam


def point_in_camera_frame(cam, right, down, forward):
    """World point at camera-frame coordinates (right, down, forward), metres."""
    h, t = math.atan2(cam._s, cam._c), CFG.tilt_down_rad
    fwd = (math.cos(t) * math.cos(h), math.cos(t) * math.sin(h), -math.sin(t))
    rgt = (math.sin(h), -math.cos(h), 0.0)
    dwn = (-math.sin(t) * math.cos(h), -math.sin(t) * math.sin(h), -math.cos(t))
    return tuple(
        p + forward * f + right * r + down * d
        for p, f, r, d in zip((cam.px, cam.py, cam.pz), fwd, rgt, dwn, strict=True)
    )


@pytest.mark.parametrize("heading", [0.0, 1.0, -2.5])
def test_optical_axis_ground_point_lands_at_image_centre(heading):
    cam = camera_at(1.0, -0.5, heading)
    dist = CFG.height_m / math.tan(CFG.tilt_down_rad)
    x = cam.px + dist * math.cos(heading)
    y = cam.py + dist * math.sin(heading)
    u, v = cam.project(x, y, 0.0)
    assert u == pytest.approx(319.5, abs=1e-6)
    assert v == pytest.approx(239.5, abs=1e-6)


def test_hand_computed_ground_point():
    # Camera at the origin heading +x, h = 0.6 m up, tilted 26 deg: the ground point
    # (2, 0.3, 0) is at right = -0.3, forward = cos26*2 + sin26*h, down = -sin26*2 + cos26*h.
    cam = camera_at()
    t, h = math.radians(26.0), CFG.height_m
    assert h == 0.6
    f = math.cos(t) * 2 + math.sin(t) * h
    d = -math.sin(t) * 2 + math.cos(t) * h
    fx = 320 / math.tan(math.radians(33.5))
    fy = 240 / math.tan(math.radians(30.0))
    u, v = cam.project(2.0, 0.3, 0.0)
    assert u == pytest.approx(319.5 + fx * -0.3 / f, abs=1e-6)
    assert v == pytest.approx(239.5 + fy * d / f, abs=1e-6)


@pytest.mark.parametrize(
    ("right", "down", "expected"),
    [
        (-math.tan(math.radians(33.5)), 0.0, (-0.5, 239.5)),
        (math.tan(math.radians(33.5)), 0.0, (639.5, 239.5)),
        (0.0, -math.tan(math.radians(30.0)), (319.5, -0.5)),
        (0.0, math.tan(math.radians(30.0)), (319.5, 479.5)),
    ],
)
def test_fov_edges_land_on_the_border(right, down, expected):
    cam = camera_at(0.3, 0.2, 0.7)
    for depth in (0.5, 2.0):
        u, v = cam.project(*point_in_camera_frame(cam, right * depth, down * depth, depth))
        assert (u, v) == pytest.approx(expected, abs=1e-6)


def test_behind_the_camera_is_not_visible():
    cam = camera_at(0.0, 0.0, 0.0)
    assert cam.project(-1.0, 0.0, 0.0) is None
    assert cam.ball(-1.0, 0.0, 0.1) is None
    # Ahead on the floor but below the bottom of the image (too close).
    assert cam.ball(0.1, 0.0, 0.1) is None
    assert cam.ball(1.5, 0.0, 0.1) is not None


def test_ball_behind_the_other_robot_is_occluded():
    cam = camera_at(0.0, 0.0, 0.0)
    robot = (1.0, 0.0, 0.0, 0.225, 0.2, 0.4)
    assert cam.ball(2.0, 0.0, 0.1, robot) is None
    assert cam.ball(2.0, 0.0, 0.1) is not None
    assert cam.ball(2.0, 1.0, 0.1, robot) is not None  # beside it


def test_goal_corners_fully_visible_are_the_projected_corners():
    cam = camera_at(1.5, 0.0, 0.0)
    feats = cam.goal()
    ul, bl, ur, br = FIELD.goal_corners
    expected = [c for p in (ul, bl, ur, br) for c in cam.project(*p)]
    assert feats == pytest.approx(expected, abs=1e-9)
    # Left of the image is the post at +y; upper corners are above lower ones.
    assert feats[0] < feats[4] and feats[1] < feats[3] and feats[5] < feats[7]


def test_goal_partly_visible_is_clipped_to_the_image():
    cam = camera_at(3.0, 0.0, 0.0)  # close: the goal fills more than the image width
    feats = cam.goal()
    assert feats is not None
    xs, ys = feats[0::2], feats[1::2]
    assert min(xs) == pytest.approx(-0.5) and max(xs) == pytest.approx(639.5)
    assert all(-0.5 - 1e-9 <= y <= 479.5 + 1e-9 for y in ys)
    assert camera_at(0.0, 0.0, math.pi).goal() is None  # facing away


def test_line_end_points_clip_and_order():
    cam = camera_at(2.0, 0.0, 0.0)
    xl, yl, xr, yr = cam.line()
    assert xl == pytest.approx(-0.5) and xr == pytest.approx(639.5)
    assert yl == pytest.approx(yr)  # seen square on, the goal line is horizontal
    assert camera_at(2.0, 0.0, math.pi).line() is None


def test_robot_plate_features():
    cam = camera_at(0.0, 0.0, 0.0)
    near = cam.robot(1.5, 0.0, 0.0, 0.225, 0.2, 0.4)
    far = cam.robot(3.0, 0.0, 0.0, 0.225, 0.2, 0.4)
    turned = cam.robot(1.5, 0.0, math.pi / 4, 0.225, 0.2, 0.4)
    assert near[0] == pytest.approx(319.5, abs=1e-6)  # straight ahead, symmetric
    assert far[1] < near[1] and far[2] < near[2]
    assert turned[1] > near[1]  # the diagonal is wider than the face
    assert cam.robot(-2.0, 0.0, 0.0, 0.225, 0.2, 0.4) is None


def test_clip_polygon_and_hull():
    square = [(-1.0, -1.0), (2.0, -1.0), (2.0, 2.0), (-1.0, 2.0)]
    clipped = clip_polygon_to_rect(square, 0.0, 0.0, 1.0, 1.0)
    assert sorted(clipped) == [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0)]
    assert clip_polygon_to_rect(square, 5.0, 5.0, 6.0, 6.0) == []
    hull = convex_hull([(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 0.5)])
    assert len(hull) == 4 and (0.5, 0.5) not in hull
