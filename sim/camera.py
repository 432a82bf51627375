"""The onboard camera: a tilted pinhole camera projecting the field to image features.

Each robot carries one camera (:class:`~cvarl.sim.config.CameraConfig`) at ``height_m`` above
the floor, ``offset_m`` ahead of its centre, looking along its heading and tilted down by
``tilt_down_rad`` (26 degrees, the paper's §5.2), with horizontal and vertical fields of view
``hfov_rad`` x ``vfov_rad`` (67 x 60 degrees) over ``width_px`` x ``height_px`` pixels.

Pixel convention (OpenCV's and numpy's): x to the right, y down, the centre of pixel
(column i, row j) at (i, j). The image therefore spans [-0.5, W - 0.5] x [-0.5, H - 0.5];
the principal point is ((W - 1) / 2, (H - 1) / 2) and the focal lengths are
``fx = (W / 2) / tan(hfov / 2)``, ``fy = (H / 2) / tan(vfov / 2)``, so a ray at the edge of
the field of view lands on the image border.

Features, in the order of :data:`cvarl.shared.features.FEATURE_NAMES`, or ``None`` when not
visible (the world turns that into a NaN row):

- ball: the projection of the ball's centre (x_c, y_c); visible when the centre is in
  front, inside the image, and not behind the other robot's body.
- goal: the corners of the goal mouth's visible region, UL = argmin(x + y),
  BL = argmin(x - y), UR = argmax(x - y), BR = argmax(x + y) over the region's vertices;
  visible when some of the mouth is in the image.
- line: the end points of the visible part of the observed line, left then right.
- robot: the other robot's body (its yellow plate, a box): x of the centre, width and
  height of the visible region's bounding box. Of the paper's centre, width and height we
  keep the centre's x (bearing) and drop its y, as :mod:`cvarl.shared.features` explains.

A partly visible object is clipped consistently: first at the near plane in 3-D, then to the
image rectangle, and the features are read off the clipped region, exactly as a blob
extractor sees them (the goal's corner rule above can be computed on a blob's pixels).
Only the ball is tested for occlusion (by the other robot's body); the goal, line and robot
are reported even where the ball or a robot covers part of them.

Rendering colours (BGR, uint8, saturated so HSV thresholds separate them cleanly) are
:data:`COLORS_BGR`: floor (0, 160, 0) green, line (255, 255, 255) white, ball (0, 0, 255)
red, goal (255, 0, 0) blue, robot (0, 255, 255) yellow, wall (150, 150, 150) grey, sky
(60, 60, 60) dark grey above the walls. The learner's own body is not drawn.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import MappingProxyType

from cvarl.sim.config import CameraConfig
from cvarl.sim.field import Field

__all__ = ["COLORS_BGR", "Camera", "clip_polygon_to_rect", "convex_hull"]

COLORS_BGR: MappingProxyType[str, tuple[int, int, int]] = MappingProxyType(
    {
        "floor": (0, 160, 0),
        "line": (255, 255, 255),
        "ball": (0, 0, 255),
        "goal": (255, 0, 0),
        "robot": (0, 255, 255),
        "wall": (150, 150, 150),
        "sky": (60, 60, 60),
    }
)

Point2 = tuple[float, float]
Point3 = tuple[float, float, float]


def clip_polygon_to_rect(
    poly: Sequence[Point2], x0: float, y0: float, x1: float, y1: float
) -> list[Point2]:
    """Clip a convex or simple polygon to an axis-aligned rectangle (Sutherland-Hodgman).

    Args:
        poly: Vertices (x, y) in order.
        x0: Left edge.
        y0: Top edge.
        x1: Right edge.
        y1: Bottom edge.

    Returns:
        The clipped polygon's vertices (empty when nothing is inside).
    """
    out = list(poly)
    for axis, bound, keep_less in ((0, x0, False), (0, x1, True), (1, y0, False), (1, y1, True)):
        if not out:
            break
        pts, out = out, []
        prev = pts[-1]
        prev_in = (prev[axis] <= bound) if keep_less else (prev[axis] >= bound)
        for cur in pts:
            cur_in = (cur[axis] <= bound) if keep_less else (cur[axis] >= bound)
            if cur_in != prev_in:
                t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                px, py = prev
                out.append((px + t * (cur[0] - px), py + t * (cur[1] - py)))
            if cur_in:
                out.append(cur)
            prev, prev_in = cur, cur_in
    return out


def convex_hull(points: Sequence[Point2]) -> list[Point2]:
    """Return the convex hull of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(set(points))
    if len(pts) <= 2:
        return pts

    def half(seq: Sequence[Point2]) -> list[Point2]:
        chain: list[Point2] = []
        for p in seq:
            while len(chain) >= 2:
                (ax, ay), (bx, by) = chain[-2], chain[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                chain.pop()
            chain.append(p)
        return chain

    lower, upper = half(pts), half(pts[::-1])
    return lower[:-1] + upper[:-1]


class Camera:
    """A pinhole camera on a robot; :meth:`set_pose` places it, the rest projects.

    Args:
        config: The camera's intrinsics and mounting.
        field: The field whose goal and line it reports.
    """

    def __init__(self, config: CameraConfig, field: Field) -> None:
        self.config = config
        self.field = field
        w, h = config.width_px, config.height_px
        self.fx = (w / 2) / math.tan(config.hfov_rad / 2)
        self.fy = (h / 2) / math.tan(config.vfov_rad / 2)
        self.cx = (w - 1) / 2
        self.cy = (h - 1) / 2
        self.x_min, self.x_max = -0.5, w - 0.5
        self.y_min, self.y_max = -0.5, h - 0.5
        self._st, self._ct = math.sin(config.tilt_down_rad), math.cos(config.tilt_down_rad)
        self._near = config.near_m
        self._offset, self._height = config.offset_m, config.height_m
        ul, bl, ur, br = field.goal_corners
        self._goal_loop = (ul, bl, br, ur)
        self.set_pose(0.0, 0.0, 0.0)

    def set_pose(self, x_m: float, y_m: float, heading_rad: float) -> None:
        """Place the camera on a robot at (x_m, y_m) heading ``heading_rad``."""
        s, c = math.sin(heading_rad), math.cos(heading_rad)
        self._s, self._c = s, c
        self.px = x_m + self._offset * c
        self.py = y_m + self._offset * s
        self.pz = self._height

    def to_camera(self, x: float, y: float, z: float) -> Point3:
        """Return a world point in camera axes (right, down, forward), metres."""
        dx, dy, dz = x - self.px, y - self.py, z - self.pz
        s, c, st, ct = self._s, self._c, self._st, self._ct
        along = c * dx + s * dy
        return (s * dx - c * dy, -st * along - ct * dz, ct * along - st * dz)

    def project(self, x: float, y: float, z: float) -> Point2 | None:
        """Return the pixel (x, y) of a world point, or ``None`` if it is behind the near plane."""
        r, d, f = self.to_camera(x, y, z)
        if f < self._near:
            return None
        return (self.cx + self.fx * r / f, self.cy + self.fy * d / f)

    def image_polygon(self, points: Sequence[Point3], pad_px: float = 0.0) -> list[Point2]:
        """Project a planar convex polygon, clipped at the near plane and to the padded image.

        Args:
            points: World vertices (x, y, z) in order.
            pad_px: Margin around the image rectangle to clip to.

        Returns:
            The image polygon (empty when nothing is in view).
        """
        return self._clip_image(self._clip_near([self.to_camera(*p) for p in points]), pad_px)

    def _clip_near(self, cam: list[Point3]) -> list[Point3]:
        near = self._near
        if all(p[2] >= near for p in cam):
            return cam
        out: list[Point3] = []
        prev = cam[-1]
        for cur in cam:
            if (cur[2] >= near) != (prev[2] >= near):
                t = (near - prev[2]) / (cur[2] - prev[2])
                out.append(
                    (prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1]), near)
                )
            if cur[2] >= near:
                out.append(cur)
            prev = cur
        return out

    def _clip_image(self, cam: list[Point3], pad_px: float) -> list[Point2]:
        if not cam:
            return []
        fx, fy, cx, cy = self.fx, self.fy, self.cx, self.cy
        img = [(cx + fx * r / f, cy + fy * d / f) for r, d, f in cam]
        x0, x1 = self.x_min - pad_px, self.x_max + pad_px
        y0, y1 = self.y_min - pad_px, self.y_max + pad_px
        if all(x0 <= u <= x1 and y0 <= v <= y1 for u, v in img):
            return img
        return clip_polygon_to_rect(img, x0, y0, x1, y1)

    # -- features -------------------------------------------------------------------------

    def ball(
        self,
        x_m: float,
        y_m: float,
        radius_m: float,
        occluder: tuple[float, float, float, float, float, float] | None = None,
    ) -> Point2 | None:
        """Return the ball's (x_c, y_c), or ``None`` when not visible.

        Args:
            x_m: Ball centre x.
            y_m: Ball centre y.
            radius_m: Ball radius (its centre is at this height).
            occluder: The other robot's box (x, y, heading, half_length, half_width, height).
        """
        uv = self.project(x_m, y_m, radius_m)
        if uv is None:
            return None
        u, v = uv
        if not (self.x_min <= u <= self.x_max and self.y_min <= v <= self.y_max):
            return None
        if occluder is not None and self._ray_hits_box(x_m, y_m, radius_m, occluder):
            return None
        return uv

    def _ray_hits_box(
        self, x: float, y: float, z: float, box: tuple[float, float, float, float, float, float]
    ) -> bool:
        bx, by, heading, half_l, half_w, height = box
        s, c = math.sin(heading), math.cos(heading)
        ox, oy = self.px - bx, self.py - by
        dx, dy, dz = x - self.px, y - self.py, z - self.pz
        lo, hi = 0.0, 1.0
        for o, d, a, b in (
            (c * ox + s * oy, c * dx + s * dy, -half_l, half_l),
            (-s * ox + c * oy, -s * dx + c * dy, -half_w, half_w),
            (self.pz, dz, 0.0, height),
        ):
            if abs(d) < 1e-12:
                if not a <= o <= b:
                    return False
                continue
            t0, t1 = (a - o) / d, (b - o) / d
            if t0 > t1:
                t0, t1 = t1, t0
            lo, hi = max(lo, t0), min(hi, t1)
            if lo > hi:
                return False
        return True

    def goal(self) -> tuple[float, ...] | None:
        """Return the goal's (x_ul, y_ul, x_bl, y_bl, x_ur, y_ur, x_br, y_br), or ``None``."""
        cam = [self.to_camera(*p) for p in self._goal_loop]
        near = self._near
        if all(p[2] < near for p in cam):
            return None
        poly = self._clip_image(self._clip_near(cam), 0.0)
        if len(poly) < 3:
            return None
        # Extremes along the diagonals, as a blob extractor reads corners off a mask.
        s_lo = s_hi = d_lo = d_hi = poly[0]
        s_min = s_max = poly[0][0] + poly[0][1]
        d_min = d_max = poly[0][0] - poly[0][1]
        for p in poly:
            s, d = p[0] + p[1], p[0] - p[1]
            if s < s_min:
                s_min, s_lo = s, p
            elif s > s_max:
                s_max, s_hi = s, p
            if d < d_min:
                d_min, d_lo = d, p
            elif d > d_max:
                d_max, d_hi = d, p
        if s_max <= s_min:
            return None
        return (s_lo[0], s_lo[1], d_lo[0], d_lo[1], d_hi[0], d_hi[1], s_hi[0], s_hi[1])

    def line(self) -> tuple[float, float, float, float] | None:
        """Return the observed line's visible end points (x_l, y_l, x_r, y_r), or ``None``."""
        x0, y0, x1, y1 = self.field.observed_line
        r0, d0, f0 = self.to_camera(x0, y0, 0.0)
        r1, d1, f1 = self.to_camera(x1, y1, 0.0)
        near = self._near
        if f0 < near and f1 < near:
            return None
        if f0 < near or f1 < near:
            t = (near - f0) / (f1 - f0)
            rn, dn = r0 + t * (r1 - r0), d0 + t * (d1 - d0)
            if f0 < near:
                r0, d0, f0 = rn, dn, near
            else:
                r1, d1, f1 = rn, dn, near
        fx, fy, cx, cy = self.fx, self.fy, self.cx, self.cy
        u0, v0 = cx + fx * r0 / f0, cy + fy * d0 / f0
        u1, v1 = cx + fx * r1 / f1, cy + fy * d1 / f1
        # Liang-Barsky against the image rectangle.
        du, dv = u1 - u0, v1 - v0
        lo, hi = 0.0, 1.0
        for p, q in (
            (-du, u0 - self.x_min),
            (du, self.x_max - u0),
            (-dv, v0 - self.y_min),
            (dv, self.y_max - v0),
        ):
            if p == 0.0:
                if q < 0:
                    return None
                continue
            t = q / p
            if p < 0:
                lo = max(lo, t)
            else:
                hi = min(hi, t)
            if lo >= hi:
                return None
        a = (u0 + lo * du, v0 + lo * dv)
        b = (u0 + hi * du, v0 + hi * dv)
        return (*a, *b) if a[0] <= b[0] else (*b, *a)

    def _box_corners(
        self, x_m: float, y_m: float, heading_rad: float, half_l: float, half_w: float, h: float
    ) -> list[Point3]:
        s, c = math.sin(heading_rad), math.cos(heading_rad)
        base = [
            (x_m + c * a - s * b, y_m + s * a + c * b)
            for a, b in ((half_l, half_w), (half_l, -half_w), (-half_l, -half_w), (-half_l, half_w))
        ]
        return [self.to_camera(px, py, z) for z in (0.0, h) for px, py in base]

    def box_polygon(
        self, x_m: float, y_m: float, heading_rad: float, half_l: float, half_w: float, h: float
    ) -> list[Point2]:
        """Return the image outline of a box on the floor, clipped to the image (may be empty)."""
        return self._box_outline(self._box_corners(x_m, y_m, heading_rad, half_l, half_w, h))

    def _box_outline(self, cam: list[Point3]) -> list[Point2]:
        near = self._near
        fx, fy, cx, cy = self.fx, self.fy, self.cx, self.cy
        pts = [(cx + fx * r / f, cy + fy * d / f) for r, d, f in cam if f >= near]
        if len(pts) < len(cam):
            for i, j in (
                (0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6),
                (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7),
            ):  # fmt: skip
                (r0, d0, f0), (r1, d1, f1) = cam[i], cam[j]
                if (f0 >= near) != (f1 >= near):
                    t = (near - f0) / (f1 - f0)
                    r, d = r0 + t * (r1 - r0), d0 + t * (d1 - d0)
                    pts.append((cx + fx * r / near, cy + fy * d / near))
        if len(pts) < 3:
            return []
        return clip_polygon_to_rect(
            convex_hull(pts), self.x_min, self.y_min, self.x_max, self.y_max
        )

    def robot(
        self, x_m: float, y_m: float, heading_rad: float, half_l: float, half_w: float, h: float
    ) -> tuple[float, float, float] | None:
        """Return another robot's (x_c, width, height) of its visible body, or ``None``."""
        cam = self._box_corners(x_m, y_m, heading_rad, half_l, half_w, h)
        near = self._near
        if all(p[2] < near for p in cam):
            return None
        if all(p[2] >= near for p in cam):
            # Fast path: all corners in front; the outline's box is the corners' box.
            fx, fy, cx, cy = self.fx, self.fy, self.cx, self.cy
            us = [cx + fx * r / f for r, _, f in cam]
            vs = [cy + fy * d / f for _, d, f in cam]
            u0, u1, v0, v1 = min(us), max(us), min(vs), max(vs)
            if u1 < self.x_min or u0 > self.x_max or v1 < self.y_min or v0 > self.y_max:
                return None
            inside = u0 >= self.x_min and u1 <= self.x_max and v0 >= self.y_min and v1 <= self.y_max
            if inside:
                return ((u0 + u1) / 2, u1 - u0, v1 - v0)
        poly = self._box_outline(cam)
        if len(poly) < 3:
            return None
        us = [p[0] for p in poly]
        vs = [p[1] for p in poly]
        u0, u1, v0, v1 = min(us), max(us), min(vs), max(vs)
        if u1 - u0 <= 0 or v1 - v0 <= 0:
            return None
        return ((u0 + u1) / 2, u1 - u0, v1 - v0)
