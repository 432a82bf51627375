"""Compiled camera of the batched world: every world's onboard projection at once.

:func:`observe_worlds` computes, for one observing robot per world, the features
:class:`~cvarl.sim.camera.Camera` computes (its docstring defines them): the ball's centre
with its visibility and its occlusion by the other robot's body, the goal mouth's corners
off its near- and image-clipped region, the observed line's visible end points, and the
other robot's body box clipped the same way. Each step of the reference is followed in
the same order (near plane in 3-D, Sutherland-Hodgman to the image rectangle, Liang-Barsky
for the line, Andrew's monotone chain for a box cut by the near plane), so the features
agree to rounding.

The output row of a world holds the objects of :data:`cvarl.sim.world.OBJECTS` side by
side (ball 2, goal 8, line 4, robot 3 columns: :data:`COLUMNS`), NaN where not visible or
not asked for. The intrinsics travel as one float64 vector (:func:`camera_vector`).
"""

from __future__ import annotations

import math
from types import MappingProxyType

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from cvarl.shared.features import FEATURE_NAMES
from cvarl.sim.camera import Camera
from cvarl.sim.world import OBJECTS

__all__ = ["COLUMNS", "WIDTH", "camera_vector", "observe_worlds"]

_ENDS = np.cumsum([len(FEATURE_NAMES[name]) for name in OBJECTS])
#: Object name -> slice of its columns in an observation row.
COLUMNS: MappingProxyType[str, slice] = MappingProxyType(
    {
        name: slice(int(end) - len(FEATURE_NAMES[name]), int(end))
        for name, end in zip(OBJECTS, _ENDS, strict=True)
    }
)
#: Width of an observation row.
WIDTH = int(_ENDS[-1])

_FX, _FY, _CX, _CY, _XMIN, _XMAX, _YMIN, _YMAX, _ST, _CT, _NEAR, _OFFSET, _HEIGHT = range(13)
_MAXV = 32


def camera_vector(camera: Camera) -> NDArray[np.float64]:
    """Return a reference camera's intrinsics and mounting as the kernel's vector."""
    c = camera.config
    return np.array(
        [
            camera.fx,
            camera.fy,
            camera.cx,
            camera.cy,
            camera.x_min,
            camera.x_max,
            camera.y_min,
            camera.y_max,
            math.sin(c.tilt_down_rad),
            math.cos(c.tilt_down_rad),
            c.near_m,
            c.offset_m,
            c.height_m,
        ],
        dtype=np.float64,
    )


@njit(cache=True, inline="always")
def _to_camera(
    k: NDArray[np.float64], px: float, py: float, s: float, c: float, x: float, y: float, z: float
) -> tuple[float, float, float]:
    dx, dy, dz = x - px, y - py, z - k[_HEIGHT]
    along = c * dx + s * dy
    return s * dx - c * dy, -k[_ST] * along - k[_CT] * dz, k[_CT] * along - k[_ST] * dz


@njit(cache=True)
def _clip_rect(pts: NDArray[np.float64], n: int, k: NDArray[np.float64]) -> int:
    """Clip the polygon pts[:n] to the image rectangle in place; return its vertex count."""
    buf = np.empty((_MAXV, 2))
    for edge in range(4):
        if n == 0:
            break
        axis = 0 if edge < 2 else 1
        bound = (k[_XMIN], k[_XMAX], k[_YMIN], k[_YMAX])[edge]
        keep_less = edge == 1 or edge == 3
        m = 0
        p0, p1 = pts[n - 1, 0], pts[n - 1, 1]
        prev_in = (pts[n - 1, axis] <= bound) if keep_less else (pts[n - 1, axis] >= bound)
        for j in range(n):
            q0, q1 = pts[j, 0], pts[j, 1]
            cur = pts[j, axis]
            cur_in = (cur <= bound) if keep_less else (cur >= bound)
            if cur_in != prev_in:
                prev_a = p0 if axis == 0 else p1
                t = (bound - prev_a) / (cur - prev_a)
                buf[m, 0], buf[m, 1] = p0 + t * (q0 - p0), p1 + t * (q1 - p1)
                m += 1
            if cur_in:
                buf[m, 0], buf[m, 1] = q0, q1
                m += 1
            p0, p1, prev_in = q0, q1, cur_in
        for j in range(m):
            pts[j, 0], pts[j, 1] = buf[j, 0], buf[j, 1]
        n = m
    return n


@njit(cache=True)
def _ray_hits_box(
    px: float,
    py: float,
    pz: float,
    x: float,
    y: float,
    z: float,
    bx: float,
    by: float,
    heading: float,
    half_l: float,
    half_w: float,
    height: float,
) -> bool:
    s, c = math.sin(heading), math.cos(heading)
    ox, oy = px - bx, py - by
    dx, dy, dz = x - px, y - py, z - pz
    lo, hi = 0.0, 1.0
    for axis in range(3):
        if axis == 0:
            o, d, a, b = c * ox + s * oy, c * dx + s * dy, -half_l, half_l
        elif axis == 1:
            o, d, a, b = -s * ox + c * oy, -s * dx + c * dy, -half_w, half_w
        else:
            o, d, a, b = pz, dz, 0.0, height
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


@njit(cache=True)
def _goal(
    k: NDArray[np.float64],
    px: float,
    py: float,
    s: float,
    c: float,
    loop: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    near = k[_NEAR]
    cam = np.empty((4, 3))
    front = 0
    for j in range(4):
        cam[j, 0], cam[j, 1], cam[j, 2] = _to_camera(
            k, px, py, s, c, loop[j, 0], loop[j, 1], loop[j, 2]
        )
        if cam[j, 2] >= near:
            front += 1
    if front == 0:
        return
    pts = np.empty((_MAXV, 2))
    n = 0
    if front == 4:
        for j in range(4):
            pts[j, 0] = k[_CX] + k[_FX] * cam[j, 0] / cam[j, 2]
            pts[j, 1] = k[_CY] + k[_FY] * cam[j, 1] / cam[j, 2]
        n = 4
    else:
        prev = 3
        for j in range(4):
            if (cam[j, 2] >= near) != (cam[prev, 2] >= near):
                t = (near - cam[prev, 2]) / (cam[j, 2] - cam[prev, 2])
                r = cam[prev, 0] + t * (cam[j, 0] - cam[prev, 0])
                d = cam[prev, 1] + t * (cam[j, 1] - cam[prev, 1])
                pts[n, 0], pts[n, 1] = k[_CX] + k[_FX] * r / near, k[_CY] + k[_FY] * d / near
                n += 1
            if cam[j, 2] >= near:
                pts[n, 0] = k[_CX] + k[_FX] * cam[j, 0] / cam[j, 2]
                pts[n, 1] = k[_CY] + k[_FY] * cam[j, 1] / cam[j, 2]
                n += 1
            prev = j
    n = _clip_rect(pts, n, k)
    if n < 3:
        return
    s_lo = s_hi = d_lo = d_hi = 0
    s_min = s_max = pts[0, 0] + pts[0, 1]
    d_min = d_max = pts[0, 0] - pts[0, 1]
    for j in range(n):
        sj, dj = pts[j, 0] + pts[j, 1], pts[j, 0] - pts[j, 1]
        if sj < s_min:
            s_min, s_lo = sj, j
        elif sj > s_max:
            s_max, s_hi = sj, j
        if dj < d_min:
            d_min, d_lo = dj, j
        elif dj > d_max:
            d_max, d_hi = dj, j
    if s_max <= s_min:
        return
    for m, j in enumerate((s_lo, d_lo, d_hi, s_hi)):
        out[2 * m], out[2 * m + 1] = pts[j, 0], pts[j, 1]


@njit(cache=True)
def _line(
    k: NDArray[np.float64],
    px: float,
    py: float,
    s: float,
    c: float,
    line: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    near = k[_NEAR]
    r0, d0, f0 = _to_camera(k, px, py, s, c, line[0], line[1], 0.0)
    r1, d1, f1 = _to_camera(k, px, py, s, c, line[2], line[3], 0.0)
    if f0 < near and f1 < near:
        return
    if f0 < near or f1 < near:
        t = (near - f0) / (f1 - f0)
        rn, dn = r0 + t * (r1 - r0), d0 + t * (d1 - d0)
        if f0 < near:
            r0, d0, f0 = rn, dn, near
        else:
            r1, d1, f1 = rn, dn, near
    u0, v0 = k[_CX] + k[_FX] * r0 / f0, k[_CY] + k[_FY] * d0 / f0
    u1, v1 = k[_CX] + k[_FX] * r1 / f1, k[_CY] + k[_FY] * d1 / f1
    du, dv = u1 - u0, v1 - v0
    lo, hi = 0.0, 1.0
    for e in range(4):
        if e == 0:
            p, q = -du, u0 - k[_XMIN]
        elif e == 1:
            p, q = du, k[_XMAX] - u0
        elif e == 2:
            p, q = -dv, v0 - k[_YMIN]
        else:
            p, q = dv, k[_YMAX] - v0
        if p == 0.0:
            if q < 0:
                return
            continue
        t = q / p
        if p < 0:
            lo = max(lo, t)
        else:
            hi = min(hi, t)
        if lo >= hi:
            return
    ax, ay = u0 + lo * du, v0 + lo * dv
    bx, by = u0 + hi * du, v0 + hi * dv
    if ax <= bx:
        out[0], out[1], out[2], out[3] = ax, ay, bx, by
    else:
        out[0], out[1], out[2], out[3] = bx, by, ax, ay


_BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)


@njit(cache=True)
def _hull(pts: NDArray[np.float64], n: int) -> int:
    """Replace pts[:n] by its convex hull, counter-clockwise; return the vertex count.

    As :func:`cvarl.sim.camera.convex_hull`: points sorted and deduplicated, then
    Andrew's monotone chain.
    """
    for a in range(1, n):  # insertion sort by (x, y)
        x, y = pts[a, 0], pts[a, 1]
        b = a - 1
        while b >= 0 and (pts[b, 0] > x or (pts[b, 0] == x and pts[b, 1] > y)):
            pts[b + 1, 0], pts[b + 1, 1] = pts[b, 0], pts[b, 1]
            b -= 1
        pts[b + 1, 0], pts[b + 1, 1] = x, y
    m = 0
    for a in range(n):
        if m == 0 or pts[a, 0] != pts[m - 1, 0] or pts[a, 1] != pts[m - 1, 1]:
            pts[m, 0], pts[m, 1] = pts[a, 0], pts[a, 1]
            m += 1
    if m <= 2:
        return m
    chain = np.empty((2 * m + 2, 2))
    h = 0
    for phase in range(2):
        start = h
        for idx in range(m):
            a = idx if phase == 0 else m - 1 - idx
            x, y = pts[a, 0], pts[a, 1]
            while h - start >= 2:
                ax, ay = chain[h - 2, 0], chain[h - 2, 1]
                bx, by = chain[h - 1, 0], chain[h - 1, 1]
                if (bx - ax) * (y - ay) - (by - ay) * (x - ax) > 0:
                    break
                h -= 1
            chain[h, 0], chain[h, 1] = x, y
            h += 1
        h -= 1  # each half's last point starts the other half
    for a in range(h):
        pts[a, 0], pts[a, 1] = chain[a, 0], chain[a, 1]
    return h


@njit(cache=True)
def _robot(
    k: NDArray[np.float64],
    px: float,
    py: float,
    s: float,
    c: float,
    x: float,
    y: float,
    h: float,
    half_l: float,
    half_w: float,
    height: float,
    out: NDArray[np.float64],
) -> None:
    near = k[_NEAR]
    cam = np.empty((8, 3))
    sh, ch = math.sin(h), math.cos(h)
    front = 0
    for z in range(2):
        for j in range(4):
            a = half_l if j < 2 else -half_l
            b = half_w if (j == 0 or j == 3) else -half_w
            idx = 4 * z + j
            cam[idx, 0], cam[idx, 1], cam[idx, 2] = _to_camera(
                k, px, py, s, c, x + ch * a - sh * b, y + sh * a + ch * b, height * z
            )
            if cam[idx, 2] >= near:
                front += 1
    if front == 0:
        return
    if front == 8:
        u0 = v0 = math.inf
        u1 = v1 = -math.inf
        for j in range(8):
            u = k[_CX] + k[_FX] * cam[j, 0] / cam[j, 2]
            v = k[_CY] + k[_FY] * cam[j, 1] / cam[j, 2]
            u0, u1, v0, v1 = min(u0, u), max(u1, u), min(v0, v), max(v1, v)
        if u1 < k[_XMIN] or u0 > k[_XMAX] or v1 < k[_YMIN] or v0 > k[_YMAX]:
            return
        if u0 >= k[_XMIN] and u1 <= k[_XMAX] and v0 >= k[_YMIN] and v1 <= k[_YMAX]:
            out[0], out[1], out[2] = (u0 + u1) / 2, u1 - u0, v1 - v0
            return
    pts = np.empty((_MAXV, 2))
    n = 0
    for j in range(8):
        if cam[j, 2] >= near:
            pts[n, 0] = k[_CX] + k[_FX] * cam[j, 0] / cam[j, 2]
            pts[n, 1] = k[_CY] + k[_FY] * cam[j, 1] / cam[j, 2]
            n += 1
    if front < 8:
        for e in range(12):
            a, b = _BOX_EDGES[e, 0], _BOX_EDGES[e, 1]
            if (cam[a, 2] >= near) != (cam[b, 2] >= near):
                t = (near - cam[a, 2]) / (cam[b, 2] - cam[a, 2])
                r = cam[a, 0] + t * (cam[b, 0] - cam[a, 0])
                d = cam[a, 1] + t * (cam[b, 1] - cam[a, 1])
                pts[n, 0], pts[n, 1] = k[_CX] + k[_FX] * r / near, k[_CY] + k[_FY] * d / near
                n += 1
    if n < 3:
        return
    n = _clip_rect(pts, _hull(pts, n), k)
    if n < 3:
        return
    u0 = v0 = math.inf
    u1 = v1 = -math.inf
    for j in range(n):
        u0, u1 = min(u0, pts[j, 0]), max(u1, pts[j, 0])
        v0, v1 = min(v0, pts[j, 1]), max(v1, pts[j, 1])
    if u1 - u0 <= 0 or v1 - v0 <= 0:
        return
    out[0], out[1], out[2] = (u0 + u1) / 2, u1 - u0, v1 - v0


@njit(cache=True, parallel=True)
def observe_worlds(
    k: NDArray[np.float64],
    goal_loop: NDArray[np.float64],
    line: NDArray[np.float64],
    box: NDArray[np.float64],
    ball_r: float,
    pose: NDArray[np.float64],
    ball: NDArray[np.float64],
    observer: int,
    other: int,
    want: NDArray[np.bool_],
    index: NDArray[np.int64],
    out: NDArray[np.float64],
) -> None:
    """Write the features robot ``observer`` sees in the worlds ``index`` into ``out``.

    Args:
        k: Camera vector (:func:`camera_vector`).
        goal_loop: The goal mouth's corners UL, BL, BR, UR (x, y, z), shape (4, 3).
        line: The observed line (x0, y0, x1, y1).
        box: The robots' (half_length_m, half_width_m, height_m).
        ball_r: Ball radius (its centre's height).
        pose: Robots' poses, shape (N, R, 3).
        ball: Balls' (x, y, vx, vy), shape (N, 4).
        observer: Index of the observing robot.
        other: Index of the robot observed as "robot" (and occluding the ball); -1: none.
        want: Which of ball, goal, line, robot to compute, shape (4,).
        index: The worlds to compute, shape (k,); the other rows of ``out`` are left alone.
        out: Out: features, shape (N, WIDTH); NaN where not visible or not wanted.
    """
    for j in prange(index.shape[0]):
        i = index[j]
        row = out[i]
        row[:] = np.nan
        x, y, h = pose[i, observer, 0], pose[i, observer, 1], pose[i, observer, 2]
        s, c = math.sin(h), math.cos(h)
        px, py = x + k[_OFFSET] * c, y + k[_OFFSET] * s
        if want[0]:
            r, d, f = _to_camera(k, px, py, s, c, ball[i, 0], ball[i, 1], ball_r)
            if f >= k[_NEAR]:
                u = k[_CX] + k[_FX] * r / f
                v = k[_CY] + k[_FY] * d / f
                if k[_XMIN] <= u <= k[_XMAX] and k[_YMIN] <= v <= k[_YMAX]:
                    hidden = other >= 0 and _ray_hits_box(
                        px,
                        py,
                        k[_HEIGHT],
                        ball[i, 0],
                        ball[i, 1],
                        ball_r,
                        pose[i, other, 0],
                        pose[i, other, 1],
                        pose[i, other, 2],
                        box[0],
                        box[1],
                        box[2],
                    )
                    if not hidden:
                        row[0], row[1] = u, v
        if want[1]:
            _goal(k, px, py, s, c, goal_loop, row[2:10])
        if want[2]:
            _line(k, px, py, s, c, line, row[10:14])
        if want[3] and other >= 0:
            _robot(
                k,
                px,
                py,
                s,
                c,
                pose[i, other, 0],
                pose[i, other, 1],
                pose[i, other, 2],
                box[0],
                box[1],
                box[2],
                row[14:17],
            )
