"""Compiled physics of the batched world: N soccer worlds stepped one control step at a time.

The kernel :func:`step_worlds` is the pymunk world's control step (:meth:`World.step
<cvarl.sim.world.World.step>`) written out for one ball and R kinematic robots per world,
and run over every world of the batch in a numba ``prange`` loop. It follows chipmunk's
own step (chipmunk 7, ``cpSpaceStep``) so that the two worlds agree contact by contact:

1. Robots' velocities from the action table (speed and yaw rate, the velocity along the
   heading at mid-step), as :class:`~cvarl.sim.world.World` sets them.
2. ``substeps`` sub-steps of dt_sub each: positions integrated first (the ball with its
   bias velocity), then the ball's contacts found against the wall and net capsules (the
   very segments the pymunk world builds, read from its space: :func:`wall_segments`) and
   the robots' boxes, then chipmunk's sequential impulses: per contact a bias impulse
   (position correction, ``collision_bias`` and ``collision_slop``), a restitution target
   ``e * v_n`` fixed before solving, and Coulomb friction on the ball's tangential surface
   speed (its spin included), for ``iterations`` passes.
3. Robots put back where they were when their body would leave the field and the goal box
   or cover a post (``blocked``), or overlap another robot (``collided``).
4. The ball's rolling resistance, spin cleared, goal, ball-out (a ball squeezed through a
   wall put back inside) and which robots touch the ball, as ``World._update_ball``.

Chipmunk's warm start (last step's impulses applied first) is left out: with the ball the
only dynamic body and every other body of infinite mass, the accumulated, clamped impulses
converge to the same values from zero.

Geometry and settings travel as one float64 vector (:data:`GEOMETRY_FIELDS` names its
entries in order), built by :func:`geometry` from the same config and the pymunk world.

Units: metres, seconds, radians, as :mod:`cvarl.sim.config`.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
from numba import njit, prange
from numpy.typing import NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.sim.config import SimConfig
from cvarl.sim.world import _TOUCH_SLACK_M, _WALL_RADIUS_M, World

__all__ = [
    "CONTACT_FIELDS",
    "GEOMETRY_FIELDS",
    "geometry",
    "motion_table",
    "scratch",
    "step_worlds",
    "wall_segments",
]

#: Names of the entries of the geometry vector, in order.
GEOMETRY_FIELDS: tuple[str, ...] = (
    "half_l",  # robot half length
    "half_w",  # robot half width
    "reach",  # robot circumradius
    "ball_r",
    "ball_m",
    "ball_i",  # ball moment of inertia (solid disc)
    "ball_e",  # ball elasticity (multiplied by the other shape's)
    "ball_u",  # ball friction (multiplied by the other shape's)
    "robot_e",
    "robot_u",
    "dt",  # control step
    "substeps",
    "iterations",
    "bias_coef",  # 1 - collision_bias ** dt_sub
    "slop",
    "decel_step",  # rolling deceleration times dt
    "rest_speed",
    "ball_out_on_wall",
    "hl",  # field half length
    "hw",  # field half width
    "diag",  # |x| + |y| bound of the corner panels
    "goal_hw",  # goal half width
    "goal_depth",
    "wall_r",
    "touch_slack",
)
(
    _HALF_L,
    _HALF_W,
    _REACH,
    _BALL_R,
    _BALL_M,
    _BALL_I,
    _BALL_E,
    _BALL_U,
    _ROBOT_E,
    _ROBOT_U,
    _DT,
    _SUBSTEPS,
    _ITERATIONS,
    _BIAS_COEF,
    _SLOP,
    _DECEL_STEP,
    _REST_SPEED,
    _BALL_OUT,
    _HL,
    _HW,
    _DIAG,
    _GOAL_HW,
    _GOAL_DEPTH,
    _WALL_R,
    _TOUCH,
) = range(len(GEOMETRY_FIELDS))

_SQRT2 = math.sqrt(2.0)
#: Columns of the contact scratch.
CONTACT_FIELDS = 10
_NX, _NY, _OVX, _OVY, _BIAS, _BOUNCE, _U, _JN, _JT, _JB = range(CONTACT_FIELDS)
_STOP = ACTION_TABLE.index((0, 0))


def _reference_shapes(config: SimConfig) -> tuple[list[tuple[float, ...]], float, float, int]:
    """Read the static capsules and solver settings off a pymunk world's own space.

    Returns:
        The segments' (ax, ay, bx, by, radius, elasticity, friction), and the space's
        collision_bias, collision_slop and iterations.
    """
    world = World(config, n_robots=1)
    world.reset(robots=[(0.0, 0.0, 0.0)], ball=(0.0, 0.0, 0.0, 0.0))
    space = world.space
    assert space is not None
    rows = [
        (s.a.x, s.a.y, s.b.x, s.b.y, s.radius, s.elasticity, s.friction)
        for s in space.shapes
        if isinstance(s, pymunk.Segment)
    ]
    settings = space.collision_bias, space.collision_slop, space.iterations
    # Empty the space before it is dropped (World._release_space says why).
    space.remove(*space.shapes, *space.bodies)
    world.space = None
    return rows, *settings


def wall_segments(config: SimConfig) -> NDArray[np.float64]:
    """Return the static capsules of the pymunk world: (S, 7) ax, ay, bx, by, r, e, u.

    They are read from a :class:`~cvarl.sim.world.World`'s own space, so both worlds
    collide the ball with the very same walls, goal sides and net.
    """
    return np.array(_reference_shapes(config)[0], dtype=np.float64)


def scratch(
    n_worlds: int, n_robots: int, n_segments: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the kernel's scratch arrays: contacts (N, S + R, 10) and robots (N, R, 6).

    One ball touches at most every capsule and every robot at once.
    """
    return (
        np.zeros((n_worlds, n_segments + n_robots, CONTACT_FIELDS)),
        np.zeros((n_worlds, n_robots, 6)),
    )


def motion_table(config: SimConfig) -> NDArray[np.float64]:
    """Return (speed_mps, yaw_rate_rad_s) per action index, shape (7, 2), as the World's."""
    r = config.robot
    return np.array(
        [(v * r.max_speed_mps, r.yaw_rate(v, phi)) for v, phi in ACTION_TABLE], dtype=np.float64
    )


def geometry(config: SimConfig) -> NDArray[np.float64]:
    """Return the geometry vector of :data:`GEOMETRY_FIELDS` for ``config``."""
    r, b, f, p = config.robot, config.ball, config.field, config.physics
    _, bias, slop, iterations = _reference_shapes(config)
    dt = 1.0 / p.control_hz
    values = {
        "half_l": r.length_m / 2,
        "half_w": r.width_m / 2,
        "reach": math.hypot(r.length_m / 2, r.width_m / 2),
        "ball_r": b.radius_m,
        "ball_m": b.mass_kg,
        "ball_i": pymunk.moment_for_circle(b.mass_kg, 0, b.radius_m),
        "ball_e": b.elasticity,
        "ball_u": b.friction,
        "robot_e": r.elasticity,
        "robot_u": r.friction,
        "dt": dt,
        "substeps": float(p.substeps),
        "iterations": float(iterations),
        "bias_coef": 1.0 - bias ** (dt / p.substeps),
        "slop": slop,
        "decel_step": b.rolling_decel_mps2 * dt,
        "rest_speed": b.rest_speed_mps,
        "ball_out_on_wall": 1.0 if p.ball_out_on_wall else 0.0,
        "hl": f.length_m / 2,
        "hw": f.width_m / 2,
        "diag": f.length_m / 2 + f.width_m / 2 - f.corner_m,
        "goal_hw": f.goal_width_m / 2,
        "goal_depth": f.goal_depth_m,
        "wall_r": _WALL_RADIUS_M,
        "touch_slack": _TOUCH_SLACK_M,
    }
    return np.array([values[k] for k in GEOMETRY_FIELDS], dtype=np.float64)


# -- field predicates (cvarl.sim.field.Field, in compiled form) ----------------------------


@njit(cache=True, inline="always")
def _inside(g: NDArray[np.float64], x: float, y: float, margin: float) -> bool:
    ax, ay = abs(x), abs(y)
    return ax <= g[_HL] - margin and ay <= g[_HW] - margin and ax + ay <= g[_DIAG] - margin * _SQRT2


@njit(cache=True, inline="always")
def _in_mouth(g: NDArray[np.float64], y: float) -> bool:
    return abs(y) < g[_GOAL_HW]


@njit(cache=True, inline="always")
def _robot_point_ok(g: NDArray[np.float64], x: float, y: float) -> bool:
    return _inside(g, x, y, 0.0) or (
        g[_HL] <= x <= g[_HL] + g[_GOAL_DEPTH] and abs(y) <= g[_GOAL_HW]
    )


@njit(cache=True)
def _may_stand(g: NDArray[np.float64], x: float, y: float, h: float) -> bool:
    hl, hw = g[_HALF_L], g[_HALF_W]
    c, s = math.cos(h), math.sin(h)
    for a, b in ((hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw)):
        if not _robot_point_ok(g, x + c * a - s * b, y + s * a + c * b):
            return False
    for py in (g[_GOAL_HW], -g[_GOAL_HW]):
        dx, dy = g[_HL] - x, py - y
        if abs(c * dx + s * dy) < hl and abs(-s * dx + c * dy) < hw:
            return False
    return True


@njit(cache=True)
def _boxes_overlap(
    ax: float, ay: float, ah: float, bx: float, by: float, bh: float, hl: float, hw: float
) -> bool:
    dx, dy = bx - ax, by - ay
    ca, sa, cb, sb = math.cos(ah), math.sin(ah), math.cos(bh), math.sin(bh)
    for k in range(4):
        if k == 0:
            ux, uy = ca, sa
        elif k == 1:
            ux, uy = -sa, ca
        elif k == 2:
            ux, uy = cb, sb
        else:
            ux, uy = -sb, cb
        dist = abs(dx * ux + dy * uy)
        ra = hl * abs(ca * ux + sa * uy) + hw * abs(-sa * ux + ca * uy)
        rb = hl * abs(cb * ux + sb * uy) + hw * abs(-sb * ux + cb * uy)
        if dist > ra + rb:
            return False
    return True


@njit(cache=True)
def _touching(g: NDArray[np.float64], px: float, py: float, h: float, x: float, y: float) -> bool:
    r = g[_BALL_R]
    dx, dy = x - px, y - py
    near = g[_REACH] + r + g[_TOUCH]
    if dx * dx + dy * dy > near * near:
        return False
    c, s = math.cos(h), math.sin(h)
    a, b = c * dx + s * dy, -s * dx + c * dy
    qa = min(max(a, -g[_HALF_L]), g[_HALF_L])
    qb = min(max(b, -g[_HALF_W]), g[_HALF_W])
    return math.hypot(a - qa, b - qb) < r + g[_TOUCH]


# -- one world ------------------------------------------------------------------------------


@njit(cache=True)
def _ball_box_contact(
    g: NDArray[np.float64], bx: float, by: float, x: float, y: float, h: float
) -> tuple[bool, float, float, float, float, float]:
    """Return (hit, nx, ny, dist, qx, qy): the ball's contact with a robot's box.

    The normal n points from the ball into the box; q is the box's surface point; dist
    is the signed separation (negative: overlapping), as chipmunk's circle-polygon test.
    """
    r, hl, hw = g[_BALL_R], g[_HALF_L], g[_HALF_W]
    c, s = math.cos(h), math.sin(h)
    dx, dy = bx - x, by - y
    a, b = c * dx + s * dy, -s * dx + c * dy
    if abs(a) > hl + r or abs(b) > hw + r:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    if abs(a) <= hl and abs(b) <= hw:
        # Centre inside the box: out through the nearest face.
        if hl - abs(a) < hw - abs(b):
            fa, fb = (1.0 if a >= 0 else -1.0), 0.0
            qa, qb = fa * hl, b
            depth = hl - abs(a)
        else:
            fa, fb = 0.0, (1.0 if b >= 0 else -1.0)
            qa, qb = a, fb * hw
            depth = hw - abs(b)
        na, nb = -fa, -fb
        dist = -depth - r
    else:
        qa = min(max(a, -hl), hl)
        qb = min(max(b, -hw), hw)
        ea, eb = qa - a, qb - b
        d = math.sqrt(ea * ea + eb * eb)
        if d >= r:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0
        na, nb = ea / d, eb / d
        dist = d - r
    nx, ny = c * na - s * nb, s * na + c * nb
    qx, qy = x + c * qa - s * qb, y + s * qa + c * qb
    return True, nx, ny, dist, qx, qy


@njit(cache=True)
def _step_one(
    g: NDArray[np.float64],
    segs: NDArray[np.float64],
    motion: NDArray[np.float64],
    pose: NDArray[np.float64],
    ball: NDArray[np.float64],
    bias: NDArray[np.float64],
    scored: NDArray[np.bool_],
    actions: NDArray[np.int64],
    contacts: NDArray[np.float64],
    robots: NDArray[np.float64],
    i: int,
    goal: NDArray[np.bool_],
    out: NDArray[np.bool_],
    touches: NDArray[np.bool_],
    blocked: NDArray[np.bool_],
    collided: NDArray[np.bool_],
) -> None:
    n_robots = pose.shape[1]
    dt = g[_DT]
    n_sub = int(g[_SUBSTEPS])
    dts = dt / n_sub
    # Per-robot scratch: the pose before the step, then velocity and yaw rate.
    rb = robots[i]
    for r in range(n_robots):
        rb[r, 0], rb[r, 1], rb[r, 2] = pose[i, r, 0], pose[i, r, 1], pose[i, r, 2]
    for r in range(n_robots):
        a = actions[i, r]
        speed, yaw = motion[a, 0], motion[a, 1]
        mid = pose[i, r, 2] + 0.5 * yaw * dt
        rb[r, 3] = speed * math.cos(mid)
        rb[r, 4] = speed * math.sin(mid)
        rb[r, 5] = yaw
    bx, by, vx, vy = ball[i, 0], ball[i, 1], ball[i, 2], ball[i, 3]
    w = 0.0
    m_inv, i_inv, rad = 1.0 / g[_BALL_M], 1.0 / g[_BALL_I], g[_BALL_R]
    n_mass = g[_BALL_M]
    t_mass = 1.0 / (m_inv + rad * rad * i_inv)
    # Chipmunk keeps the bias velocity until the next position update, across steps.
    vbx, vby = bias[i, 0], bias[i, 1]
    # Per-contact scratch: normal, the other body's velocity at the contact, bias and
    # bounce targets, friction, and the accumulated normal, friction and bias impulses.
    ct = contacts[i]
    for _ in range(n_sub):
        for r in range(n_robots):
            pose[i, r, 0] += rb[r, 3] * dts
            pose[i, r, 1] += rb[r, 4] * dts
            pose[i, r, 2] += rb[r, 5] * dts
        bx += (vx + vbx) * dts
        by += (vy + vby) * dts
        vbx = vby = 0.0
        k = 0
        for s in range(segs.shape[0]):
            ax, ay, ex, ey, sr = segs[s, 0], segs[s, 1], segs[s, 2], segs[s, 3], segs[s, 4]
            sx, sy = ex - ax, ey - ay
            t = ((bx - ax) * sx + (by - ay) * sy) / (sx * sx + sy * sy)
            t = min(max(t, 0.0), 1.0)
            qx, qy = ax + t * sx, ay + t * sy
            dx, dy = qx - bx, qy - by
            d2 = dx * dx + dy * dy
            rsum = rad + sr
            if d2 < rsum * rsum and k < ct.shape[0]:
                d = math.sqrt(d2)
                nx, ny = dx / d, dy / d
                ct[k, _NX], ct[k, _NY], ct[k, _OVX], ct[k, _OVY] = nx, ny, 0.0, 0.0
                ct[k, _BIAS] = -g[_BIAS_COEF] * min(0.0, d - rsum + g[_SLOP]) / dts
                ct[k, _BOUNCE] = -(vx * nx + vy * ny) * g[_BALL_E] * segs[s, 5]
                ct[k, _U] = g[_BALL_U] * segs[s, 6]
                k += 1
        for r in range(n_robots):
            x, y, h = pose[i, r, 0], pose[i, r, 1], pose[i, r, 2]
            hit, nx, ny, dist, qx, qy = _ball_box_contact(g, bx, by, x, y, h)
            if hit and k < ct.shape[0]:
                r2x, r2y = qx - x, qy - y
                ovx, ovy = rb[r, 3] - rb[r, 5] * r2y, rb[r, 4] + rb[r, 5] * r2x
                ct[k, _NX], ct[k, _NY], ct[k, _OVX], ct[k, _OVY] = nx, ny, ovx, ovy
                ct[k, _BIAS] = -g[_BIAS_COEF] * min(0.0, dist + g[_SLOP]) / dts
                # Relative normal velocity (other minus ball; the ball's spin is normal-free).
                ct[k, _BOUNCE] = ((ovx - vx) * nx + (ovy - vy) * ny) * g[_BALL_E] * g[_ROBOT_E]
                ct[k, _U] = g[_BALL_U] * g[_ROBOT_U]
                k += 1
        for c in range(k):
            ct[c, _JN] = ct[c, _JT] = ct[c, _JB] = 0.0
        for _it in range(int(g[_ITERATIONS])):
            for c in range(k):
                nx, ny = ct[c, _NX], ct[c, _NY]
                tx, ty = -ny, nx
                # Ball surface point r1 = rad * n: its velocity v + w x r1 = v + w rad t.
                rvx_c = ct[c, _OVX] - (vx - w * rad * ny)
                rvy_c = ct[c, _OVY] - (vy + w * rad * nx)
                vbn = -(vbx * nx + vby * ny)
                vrn = rvx_c * nx + rvy_c * ny
                vrt = rvx_c * tx + rvy_c * ty
                jbn = (ct[c, _BIAS] - vbn) * n_mass
                jb_old = ct[c, _JB]
                ct[c, _JB] = max(jb_old + jbn, 0.0)
                jn = -(ct[c, _BOUNCE] + vrn) * n_mass
                jn_old = ct[c, _JN]
                ct[c, _JN] = max(jn_old + jn, 0.0)
                jt_max = ct[c, _U] * ct[c, _JN]
                jt = -vrt * t_mass
                jt_old = ct[c, _JT]
                ct[c, _JT] = min(max(jt_old + jt, -jt_max), jt_max)
                djb = ct[c, _JB] - jb_old
                vbx -= nx * djb * m_inv
                vby -= ny * djb * m_inv
                djn, djt = ct[c, _JN] - jn_old, ct[c, _JT] - jt_old
                jx, jy = nx * djn + tx * djt, ny * djn + ty * djt
                vx -= jx * m_inv
                vy -= jy * m_inv
                # Torque of the impulse at r1 = rad * n: r1 x j = rad * djt.
                w -= rad * djt * i_inv
    bias[i, 0], bias[i, 1] = vbx, vby
    # Robots held back by the walls and the posts, then robot-robot overlaps.
    reach = g[_REACH]
    for r in range(n_robots):
        x, y, h = pose[i, r, 0], pose[i, r, 1], pose[i, r, 2]
        blocked[i, r] = False
        collided[i, r] = False
        if _inside(g, x, y, reach):
            continue
        if not _may_stand(g, x, y, h):
            blocked[i, r] = True
            pose[i, r, 0], pose[i, r, 1], pose[i, r, 2] = rb[r, 0], rb[r, 1], rb[r, 2]
    close = 4.0 * reach * reach
    for a in range(n_robots):
        for b in range(a + 1, n_robots):
            dx, dy = pose[i, a, 0] - pose[i, b, 0], pose[i, a, 1] - pose[i, b, 1]
            if dx * dx + dy * dy < close and _boxes_overlap(
                pose[i, a, 0],
                pose[i, a, 1],
                pose[i, a, 2],
                pose[i, b, 0],
                pose[i, b, 1],
                pose[i, b, 2],
                g[_HALF_L],
                g[_HALF_W],
            ):
                collided[i, a] = True
                collided[i, b] = True
    for r in range(n_robots):
        if collided[i, r]:
            pose[i, r, 0], pose[i, r, 1], pose[i, r, 2] = rb[r, 0], rb[r, 1], rb[r, 2]
    # The ball: rolling resistance, goal, out, touches (World._update_ball).
    speed = math.hypot(vx, vy)
    if speed > 0.0:
        left = speed - g[_DECEL_STEP]
        if left <= g[_REST_SPEED]:
            vx = vy = 0.0
        else:
            f = left / speed
            vx, vy = vx * f, vy * f
    goal[i] = False
    if not scored[i] and bx > g[_HL] + rad and _in_mouth(g, by):
        scored[i] = True
        goal[i] = True
    out[i] = False
    if not scored[i] and not (bx > g[_HL] - rad and _in_mouth(g, by)):
        if not _inside(g, bx, by, rad - g[_WALL_R]):
            bx, by = _clamp_inside(g, bx, by, rad)
            vx = vy = 0.0
        if g[_BALL_OUT] > 0.0:
            if bx > 0 and _in_mouth(g, by):
                out[i] = abs(by) > g[_HW] - rad - 0.005
            else:
                out[i] = not _inside(g, bx, by, rad + 0.005)
    ball[i, 0], ball[i, 1], ball[i, 2], ball[i, 3] = bx, by, vx, vy
    for r in range(n_robots):
        touches[i, r] = _touching(g, pose[i, r, 0], pose[i, r, 1], pose[i, r, 2], bx, by)


@njit(cache=True)
def _clamp_inside(g: NDArray[np.float64], x: float, y: float, margin: float) -> tuple[float, float]:
    lx, ly = g[_HL] - margin, g[_HW] - margin
    x, y = min(max(x, -lx), lx), min(max(y, -ly), ly)
    d = g[_DIAG] - margin * _SQRT2
    excess = abs(x) + abs(y) - d
    if excess > 0:
        x -= math.copysign(excess / 2, x)
        y -= math.copysign(excess / 2, y)
    return x, y


@njit(cache=True, parallel=True)
def step_worlds(
    g: NDArray[np.float64],
    segs: NDArray[np.float64],
    motion: NDArray[np.float64],
    pose: NDArray[np.float64],
    ball: NDArray[np.float64],
    bias: NDArray[np.float64],
    scored: NDArray[np.bool_],
    actions: NDArray[np.int64],
    contacts: NDArray[np.float64],
    robots: NDArray[np.float64],
    goal: NDArray[np.bool_],
    out: NDArray[np.bool_],
    touches: NDArray[np.bool_],
    blocked: NDArray[np.bool_],
    collided: NDArray[np.bool_],
) -> None:
    """Advance every world of the batch by one control step, in place.

    Args:
        g: Geometry vector (:func:`geometry`).
        segs: Static capsules (:func:`wall_segments`), shape (S, 7).
        motion: (speed_mps, yaw_rad_s) per action (:func:`motion_table`), shape (7, 2).
        pose: Robots' (x_m, y_m, heading_rad), shape (N, R, 3); updated.
        ball: Balls' (x_m, y_m, vx_mps, vy_mps), shape (N, 4); updated.
        bias: Balls' bias velocities (chipmunk's position correction, applied at the
            next sub-step's position update), shape (N, 2); updated.
        scored: Whether each world's ball is in the goal already, shape (N,); updated.
        actions: Action index per robot, shape (N, R), each in 0..6.
        contacts: Scratch, shape (N, C, CONTACT_FIELDS): C bounds one ball's contacts
            in a sub-step (every capsule and every robot: :func:`scratch`).
        robots: Scratch, shape (N, R, 6).
        goal: Out: the ball went in during this step, shape (N,).
        out: Out: the ball touched a wall outside the mouth, shape (N,).
        touches: Out: robot touches the ball after the step, shape (N, R).
        blocked: Out: robot was held back by a wall or a post, shape (N, R).
        collided: Out: robot's body would have overlapped another's, shape (N, R).
    """
    for i in prange(pose.shape[0]):
        _step_one(
            g,
            segs,
            motion,
            pose,
            ball,
            bias,
            scored,
            actions,
            contacts,
            robots,
            i,
            goal,
            out,
            touches,
            blocked,
            collided,
        )
