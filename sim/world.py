"""The multi-robot soccer world: pymunk physics, one camera per robot, fixed control rate.

A :class:`World` holds the walled field, one ball and ``n_robots`` car-like robots with
4-wheel steering, each with its own :class:`~cvarl.sim.camera.Camera` (optionally its own
:class:`~cvarl.sim.config.CameraConfig`). The single-learner Gymnasium envs and the data
collector are views of it; a simulated fleet drives it the same way::

    world = World(SimConfig(), n_robots=2)
    world.reset(seed=0, robots=[(0.0, 0.0, 0.0), (2.0, 0.5, math.pi)], ball=(1.0, 0.0, 0.0, 0.0))
    events = world.step({0: 0, 1: 3})  # robot id -> action index (missing = stop)
    y = world.observe(0)  # {"ball": (2,), "goal": (8,), "line": (4,), "robot": (3,)}
    frame = world.render(0)  # BGR uint8 (H, W, 3)

Physics: top-down 2-D pymunk space without gravity, built afresh by every :meth:`reset`
(pymunk caches contact impulses, so no episode inherits state from the one before). The ball
is a dynamic circle; its rolling resistance is a constant deceleration applied once per
control step, so a free ball slows monotonically and stops. Robots are kinematic boxes: they
push (kick) the ball with their bodies and are not pushed back; a robot whose body would
leave the field and the goal box, or overlap a post or another robot, is put back where it
was (``blocked`` / ``collisions``). Each control step (``physics.control_hz``,
30 Hz) runs ``physics.substeps`` pymunk steps.

Speed: pymunk's Python properties cost 2-3 us per access, more than a whole chipmunk
sub-step of this small space, so the hot path calls chipmunk through pymunk's own cffi
binding (``pymunk._chipmunk_cffi.lib``: ``cpSpaceStep``, ``cpBodyGetPosition``, ...) on the
bodies pymunk built; robot poses are cached as floats after each step.

Action model (:data:`cvarl.shared.actions.ACTION_TABLE`): speed = v * max_speed_mps and yaw
rate = 2 * speed * tan(phi * max_steer_rad) / wheelbase_m; velocities change instantly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import NamedTuple

import numpy as np
import pymunk
from numpy.typing import NDArray
from pymunk._chipmunk_cffi import lib as _cp

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.errors import ConfigError
from cvarl.shared.features import FEATURE_NAMES
from cvarl.sim.camera import Camera
from cvarl.sim.config import CameraConfig, SimConfig
from cvarl.sim.field import Field
from cvarl.sim.render import blank_frame, render_frame

__all__ = ["OBJECTS", "StepEvents", "World", "WorldSnapshot", "features_to_arrays"]

#: Object kinds a robot observes, in this order.
OBJECTS: tuple[str, ...] = tuple(FEATURE_NAMES)

_STOP = 3
_WALL_RADIUS_M = 0.05
_TOUCH_SLACK_M = 0.01
#: The goal's sides and back are a net: they absorb most of the ball's speed.
_NET_ELASTICITY = 0.1

Pose = tuple[float, float, float]
BallState = tuple[float, float, float, float]


class StepEvents(NamedTuple):
    """What happened during one control step.

    Attributes:
        goal: The ball crossed the goal line inside the goal during this step.
        ball_out: The ball touched a wall outside the goal mouth.
        collisions: Pairs (i, j), i < j, of robots whose bodies would have overlapped.
        touches: Ids of robots whose bodies touch the ball after the step.
        blocked: Ids of robots held back by a wall.
    """

    goal: bool
    ball_out: bool
    collisions: tuple[tuple[int, int], ...]
    touches: tuple[int, ...]
    blocked: tuple[int, ...]


class WorldSnapshot(NamedTuple):
    """A world's state (:meth:`World.snapshot`): poses, ball, steps and the goal flag."""

    poses: tuple[Pose, ...]
    ball: BallState
    steps: int
    scored: bool


def _boxes_overlap(a: Pose, b: Pose, half_l: float, half_w: float) -> bool:
    """Separating-axis test of two equal oriented rectangles."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    axes = []
    for h in (a[2], b[2]):
        c, s = math.cos(h), math.sin(h)
        axes.append((c, s))
        axes.append((-s, c))
    ca, sa, cb, sb = axes[0][0], axes[0][1], axes[2][0], axes[2][1]
    for ax, ay in axes:
        dist = abs(dx * ax + dy * ay)
        ra = half_l * abs(ca * ax + sa * ay) + half_w * abs(-sa * ax + ca * ay)
        rb = half_l * abs(cb * ax + sb * ay) + half_w * abs(-sb * ax + cb * ay)
        if dist > ra + rb:
            return False
    return True


class World:
    """The field, a ball and ``n_robots`` robots, stepped at the control rate.

    Args:
        config: Sizes, speeds, camera and physics settings.
        n_robots: Number of robots (ids 0 .. n_robots - 1); at least 1.
        cameras: Optional per-robot camera configs (robots differ, as the paper's did);
            default ``config.camera`` for every robot.

    Raises:
        ConfigError: If ``n_robots`` < 1 or ``cameras`` has the wrong length.
    """

    def __init__(
        self,
        config: SimConfig | None = None,
        *,
        n_robots: int = 2,
        cameras: Sequence[CameraConfig] | None = None,
    ) -> None:
        self.config = config = config or SimConfig()
        if n_robots < 1:
            raise ConfigError(f"n_robots: expected >= 1, got {n_robots}")
        camera_configs = list(cameras) if cameras is not None else [config.camera] * n_robots
        if len(camera_configs) != n_robots:
            raise ConfigError(
                f"cameras: expected one camera config per robot ({n_robots}), "
                f"got {len(camera_configs)}"
            )
        self.n_robots = n_robots
        self._ids = frozenset(range(n_robots))
        self._default_other = [
            next((i for i in range(n_robots) if i != rid), None) for rid in range(n_robots)
        ]
        self.field = Field(config.field)
        self.cameras = [Camera(c, self.field) for c in camera_configs]
        self._backgrounds = [blank_frame(cam) for cam in self.cameras]
        r = config.robot
        self._half_l, self._half_w, self._height = r.length_m / 2, r.width_m / 2, r.height_m
        self._dt = 1.0 / config.physics.control_hz
        self._dt_sub = self._dt / config.physics.substeps
        self._substeps = config.physics.substeps
        self._motion = tuple((v * r.max_speed_mps, r.yaw_rate(v, phi)) for v, phi in ACTION_TABLE)
        self._radius = config.ball.radius_m
        self._decel_step = config.ball.rolling_decel_mps2 * self._dt
        self._rest_speed = config.ball.rest_speed_mps
        self._ball_out_on_wall = config.physics.ball_out_on_wall
        g = self.field.goal_half_width_m
        self._posts = ((self.field.half_length_m, g), (self.field.half_length_m, -g))
        #: Circumradius of a robot's footprint.
        self._reach = math.hypot(self._half_l, self._half_w)
        self.goal_truth: Mapping[str, float] = MappingProxyType(
            {
                "x_m": self.field.half_length_m,
                "y_left_m": self.field.goal_half_width_m,
                "y_right_m": -self.field.goal_half_width_m,
                "height_m": config.field.goal_height_m,
                "depth_m": config.field.goal_depth_m,
            }
        )
        self.rng = np.random.default_rng()
        self.steps = 0
        self._scored = False
        self.space: pymunk.Space | None = None

    # -- episode --------------------------------------------------------------------------

    def reset(
        self,
        *,
        robots: Sequence[Pose],
        ball: BallState,
        seed: int | None = None,
    ) -> None:
        """Build the episode's space afresh with the given robot poses and ball state.

        Args:
            robots: (x_m, y_m, heading_rad) per robot id.
            ball: (x_m, y_m, vx_mps, vy_mps).
            seed: Seeds the pixel-noise generator (only used when camera noise is on).

        Poses are not checked against the walls, so a frame can be rendered from anywhere;
        in play, a robot through a wall stays blocked until it drives clear, a ball beyond
        the goal line between the posts counts as in the goal, and any other ball outside
        the walls is put back inside on the first step.

        Raises:
            ConfigError: If the number of poses differs from ``n_robots`` or a value is not
                finite.
        """
        if len(robots) != self.n_robots:
            raise ConfigError(f"robots: expected {self.n_robots} poses, got {len(robots)}")
        values = [v for pose in robots for v in pose] + list(ball)
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f"reset: robots {list(robots)} and ball {ball} must be finite")
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        cfg = self.config
        self._release_space()
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.collision_slop = 0.001  # metres; pymunk's default 0.1 assumes pixels
        # The walls' own static body, not space.static_body: it is added and removed like
        # every other body (_release_space says why).
        walls = pymunk.Body(body_type=pymunk.Body.STATIC)
        space.add(walls)
        for a, b in self.field.walls:
            self._add_wall(space, walls, a, b, centre=(0.0, 0.0), elasticity=1.0)
        goal_centre = (self.field.half_length_m + cfg.field.goal_depth_m / 2, 0.0)
        for a, b in self.field.goal_box:
            self._add_wall(space, walls, a, b, centre=goal_centre, elasticity=_NET_ELASTICITY)
        bc = cfg.ball
        self._ball = pymunk.Body(bc.mass_kg, pymunk.moment_for_circle(bc.mass_kg, 0, bc.radius_m))
        self._ball.position = (ball[0], ball[1])
        self._ball.velocity = (ball[2], ball[3])
        self._ball_xy = (float(ball[0]), float(ball[1]))
        self._ball_state = (float(ball[0]), float(ball[1]), float(ball[2]), float(ball[3]))
        shape = pymunk.Circle(self._ball, bc.radius_m)
        shape.elasticity, shape.friction = bc.elasticity, bc.friction
        space.add(self._ball, shape)
        hl, hw = self._half_l, self._half_w
        self._robots: list[pymunk.Body] = []
        for x, y, heading in robots:
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            body.position, body.angle = (x, y), heading
            box = pymunk.Poly(body, [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)])
            box.elasticity, box.friction = cfg.robot.elasticity, cfg.robot.friction
            space.add(body, box)
            self._robots.append(body)
        self.space = space
        self._space_ptr = space._space
        self._ball_ptr = self._ball._body
        self._robot_ptrs = [b._body for b in self._robots]
        self._poses: list[Pose] = [(float(x), float(y), float(h)) for x, y, h in robots]
        self.steps = 0
        self._scored = self.field.scored(ball[0], ball[1], self._radius)

    def _release_space(self) -> None:
        """Empty the previous episode's space of every body and shape, then drop it.

        Every pymunk Body and Shape holds a cffi handle to itself, so only the garbage
        collector frees it, in whichever thread collects; the space's chipmunk memory is
        freed by reference count, here. cffi lets go of the GIL in each chipmunk call, so a
        body still in the space when both go has the two finalisers interleave: the
        collector asks chipmunk to remove the body from a space this thread is walking
        ("!space->locked"), has just emptied ("Cannot remove a body that was not added")
        or has freed (a segfault). So nothing stays in it, the walls' static body included
        (``space.static_body`` is not in ``space.bodies`` and stayed: the rare abort of
        issue 41, reproduced by ``tests/sim/test_chipmunk_stress.py``).
        """
        old = getattr(self, "space", None)
        if old is not None:
            self.space = None
            old.remove(*old.shapes, *old.bodies)
            self._space_ptr = None  # the hot path's pointer held the chipmunk space

    def __del__(self) -> None:
        # The last episode's space is emptied too, as reset empties the earlier ones: a
        # dropped world's space, bodies and shapes were freed in the order its attributes
        # went (the hot path keeps chipmunk pointers of its own), and a refit worker died
        # of a segfault in chipmunk once in about 10 full test runs.
        self._release_space()

    @staticmethod
    def _add_wall(
        space: pymunk.Space,
        body: pymunk.Body,
        a: tuple[float, float],
        b: tuple[float, float],
        *,
        centre: tuple[float, float],
        elasticity: float,
    ) -> None:
        """Add a wall whose inner face lies on the segment a-b (shifted away from ``centre``).

        The ball's restitution against it is ``elasticity`` times the ball's own.
        """
        dx, dy = b[0] - a[0], b[1] - a[1]
        n = math.hypot(dx, dy)
        nx, ny = dy / n, -dx / n
        mx, my = (a[0] + b[0]) / 2 - centre[0], (a[1] + b[1]) / 2 - centre[1]
        if nx * mx + ny * my < 0:
            nx, ny = -nx, -ny
        r = _WALL_RADIUS_M
        seg = pymunk.Segment(
            body,
            (a[0] + r * nx, a[1] + r * ny),
            (b[0] + r * nx, b[1] + r * ny),
            r,
        )
        seg.elasticity, seg.friction = elasticity, 0.5
        space.add(seg)

    def _require_reset(self) -> pymunk.Space:
        if self.space is None:
            raise RuntimeError(f"{type(self).__name__}: call reset() before step() or observe()")
        return self.space

    # -- stepping -------------------------------------------------------------------------

    def step(self, commands: Mapping[int, int]) -> StepEvents:
        """Advance one control step.

        Args:
            commands: Robot id -> action index (0..6); robots not named stop.

        Returns:
            The step's events.

        Raises:
            IndexError: If an action index is not in 0..6 or a robot id is unknown.
        """
        self._require_reset()
        dt, motion, ptrs, n = self._dt, self._motion, self._robot_ptrs, self.n_robots
        if not self._ids.issuperset(commands):
            bad = sorted(set(commands) - self._ids)
            raise IndexError(f"commands: robot id {bad[0]}: expected 0..{n - 1}")
        prev = self._poses
        for rid in range(n):
            action = commands.get(rid, _STOP)
            if not 0 <= action < 7:
                raise IndexError(f"commands[{rid}]: action {action}: expected 0..6")
            speed, yaw = motion[action]
            mid = prev[rid][2] + 0.5 * yaw * dt
            _cp.cpBodySetVelocity(ptrs[rid], (speed * math.cos(mid), speed * math.sin(mid)))
            _cp.cpBodySetAngularVelocity(ptrs[rid], yaw)
        space_ptr, dt_sub = self._space_ptr, self._dt_sub
        for _ in range(self._substeps):
            _cp.cpSpaceStep(space_ptr, dt_sub)
        poses = []
        for ptr in ptrs:
            p = _cp.cpBodyGetPosition(ptr)
            poses.append((p.x, p.y, _cp.cpBodyGetAngle(ptr)))
        self._poses = poses
        blocked, collisions = self._constrain_robots(prev)
        return self._update_ball(blocked, collisions)

    def _may_stand(self, x: float, y: float, h: float) -> bool:
        """Return whether a robot body at (x, y, h) is clear of the walls and the posts."""
        field, hl, hw = self.field, self._half_l, self._half_w
        c, s = math.cos(h), math.sin(h)
        for a, b in ((hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw)):
            if not field.robot_may_stand(x + c * a - s * b, y + s * a + c * b):
                return False
        for px, py in self._posts:
            dx, dy = px - x, py - y
            if abs(c * dx + s * dy) < hl and abs(-s * dx + c * dy) < hw:
                return False
        return True

    def _put_back(self, rid: int, pose: Pose) -> None:
        ptr = self._robot_ptrs[rid]
        _cp.cpBodySetPosition(ptr, (pose[0], pose[1]))
        _cp.cpBodySetAngle(ptr, pose[2])
        _cp.cpBodySetVelocity(ptr, (0.0, 0.0))
        _cp.cpBodySetAngularVelocity(ptr, 0.0)
        self._poses[rid] = pose

    def _constrain_robots(
        self, prev: list[Pose]
    ) -> tuple[tuple[int, ...], tuple[tuple[int, int], ...]]:
        field, hl, hw, poses = self.field, self._half_l, self._half_w, self._poses
        reach = self._reach
        blocked = []
        for rid, (x, y, h) in enumerate(poses):
            if field.inside(x, y, reach):
                continue
            if not self._may_stand(x, y, h):
                blocked.append(rid)
                self._put_back(rid, prev[rid])
        collisions = []
        n = len(poses)
        if n > 1:
            close = 4.0 * reach * reach
            for i in range(n):
                for j in range(i + 1, n):
                    a, b = poses[i], poses[j]
                    dx, dy = a[0] - b[0], a[1] - b[1]
                    if dx * dx + dy * dy < close and _boxes_overlap(a, b, hl, hw):
                        collisions.append((i, j))
            for k in {k for pair in collisions for k in pair}:
                self._put_back(k, prev[k])
        return tuple(blocked), tuple(collisions)

    def _update_ball(
        self, blocked: tuple[int, ...], collisions: tuple[tuple[int, int], ...]
    ) -> StepEvents:
        ptr, field, r = self._ball_ptr, self.field, self._radius
        p = _cp.cpBodyGetPosition(ptr)
        x, y = p.x, p.y
        v = _cp.cpBodyGetVelocity(ptr)
        vx, vy = v.x, v.y
        speed = math.hypot(vx, vy)
        if speed > 0.0:
            left = speed - self._decel_step
            if left <= self._rest_speed:
                vx = vy = 0.0
            else:
                k = left / speed
                vx, vy = vx * k, vy * k
            _cp.cpBodySetVelocity(ptr, (vx, vy))
        _cp.cpBodySetAngularVelocity(ptr, 0.0)
        goal = False
        if not self._scored and field.scored(x, y, r):
            self._scored = goal = True
        ball_out = False
        if not self._scored and not (x > field.half_length_m - r and field.in_mouth(y)):
            if not field.inside(x, y, r - _WALL_RADIUS_M):
                # Squeezed through by a kinematic robot: put it back against the wall.
                x, y = field.clamp_inside(x, y, r)
                vx = vy = 0.0
                _cp.cpBodySetPosition(ptr, (x, y))
                _cp.cpBodySetVelocity(ptr, (0.0, 0.0))
            ball_out = self._ball_out_on_wall and field.touches_wall(x, y, r)
        self._ball_xy = (x, y)
        self._ball_state = (x, y, vx, vy)
        touches = self.touches()
        self.steps += 1
        return StepEvents(
            goal=goal, ball_out=ball_out, collisions=collisions, touches=touches, blocked=blocked
        )

    def _touching(self, rid: int, x: float, y: float) -> bool:
        px, py, h = self._poses[rid]
        dx, dy = x - px, y - py
        near = self._reach + self._radius + _TOUCH_SLACK_M
        if dx * dx + dy * dy > near * near:
            return False
        c, s = math.cos(h), math.sin(h)
        a, b = c * dx + s * dy, -s * dx + c * dy
        qa = min(max(a, -self._half_l), self._half_l)
        qb = min(max(b, -self._half_w), self._half_w)
        return math.hypot(a - qa, b - qb) < self._radius + _TOUCH_SLACK_M

    # -- state ----------------------------------------------------------------------------

    def robot_pose(self, robot_id: int) -> Pose:
        """Return robot ``robot_id``'s (x_m, y_m, heading_rad)."""
        self._require_reset()
        return self._poses[robot_id]

    def ball_state(self) -> BallState:
        """Return the ball's (x_m, y_m, vx_mps, vy_mps)."""
        self._require_reset()
        return self._ball_state

    def snapshot(self) -> WorldSnapshot:
        """Return the world's state: what :meth:`restore` puts back (a planner's start)."""
        self._require_reset()
        return WorldSnapshot(tuple(self._poses), self._ball_state, self.steps, self._scored)

    def restore(self, snapshot: WorldSnapshot) -> None:
        """Put the robots, the ball, the step count and the goal flag back to a snapshot.

        The space is kept (no rebuild): a planner restores one scratch world thousands of
        times a trial. Robots stand still until their next command, as after a reset; the
        physics engine's contact cache is not part of the state, so a restored world's
        future matches the snapshotted one's exactly until the ball touches something
        and closely after.
        """
        self._require_reset()
        for rid, pose in enumerate(snapshot.poses):
            self._put_back(rid, pose)
        self._poses = list(snapshot.poses)
        x, y, vx, vy = snapshot.ball
        _cp.cpBodySetPosition(self._ball_ptr, (x, y))
        _cp.cpBodySetVelocity(self._ball_ptr, (vx, vy))
        _cp.cpBodySetAngularVelocity(self._ball_ptr, 0.0)
        self._ball_xy = (x, y)
        self._ball_state = snapshot.ball
        self.steps = snapshot.steps
        self._scored = snapshot.scored

    def touches(self) -> tuple[int, ...]:
        """Return the robots whose body touches the ball now (a step reports them too)."""
        self._require_reset()
        x, y = self._ball_xy
        return tuple(rid for rid in range(self.n_robots) if self._touching(rid, x, y))

    def set_ball(self, state: BallState) -> None:
        """Move the ball and set its velocity (a re-launch or a referee's placement)."""
        self._require_reset()
        _cp.cpBodySetPosition(self._ball_ptr, (state[0], state[1]))
        _cp.cpBodySetVelocity(self._ball_ptr, (state[2], state[3]))
        self._ball_xy = (state[0], state[1])
        self._ball_state = (float(state[0]), float(state[1]), float(state[2]), float(state[3]))
        self._scored = self.field.scored(state[0], state[1], self._radius)

    def default_other(self, robot_id: int) -> int | None:
        """Return the robot that ``robot_id`` observes as "robot": the lowest other id."""
        return self._default_other[robot_id]

    def truth(self, robot_id: int, other_id: int | None = None) -> dict[str, object]:
        """Return the true world state from robot ``robot_id``'s point of view.

        Args:
            robot_id: The observing robot.
            other_id: The robot reported as "other"; default :meth:`default_other`.

        Returns:
            ``{"pose": (x, y, heading), "ball": (x, y, vx, vy), "other": pose or None,
            "goal": {x_m, y_left_m, y_right_m, height_m, depth_m}, "step": int}``.
        """
        self._require_reset()
        other = self._default_other[robot_id] if other_id is None else other_id
        return {
            "pose": self._poses[robot_id],
            "ball": self._ball_state,
            "other": None if other is None else self._poses[other],
            "goal": self.goal_truth,
            "step": self.steps,
        }

    # -- observation ----------------------------------------------------------------------

    def observe_tuples(
        self,
        robot_id: int,
        objects: Sequence[str] = OBJECTS,
        other_id: int | None = None,
    ) -> dict[str, tuple[float, ...] | None]:
        """Return robot ``robot_id``'s features as tuples (``None`` = not visible).

        Args:
            robot_id: The observing robot.
            objects: Which of ball, goal, line, robot to compute.
            other_id: The robot reported as "robot"; default :meth:`default_other`.

        Returns:
            Object name -> features in the order of ``FEATURE_NAMES`` (pixels), or ``None``.
        """
        out = self._exact_features(robot_id, objects, other_id)
        noise = self.cameras[robot_id].config.noise_px
        if noise > 0:
            for name, feats in out.items():
                if feats is not None:
                    out[name] = tuple(
                        float(v) for v in np.add(feats, self.rng.normal(0.0, noise, len(feats)))
                    )
        return out

    def in_view(
        self, robot_id: int, objects: Sequence[str] = OBJECTS, other_id: int | None = None
    ) -> dict[str, bool]:
        """Return which objects robot ``robot_id``'s camera sees now.

        The same answer as :meth:`observe_tuples` (a feature vector or ``None``), without
        drawing its pixel noise, so asking does not change the trial's noise stream.
        """
        features = self._exact_features(robot_id, objects, other_id)
        return {name: feats is not None for name, feats in features.items()}

    def _exact_features(
        self, robot_id: int, objects: Sequence[str], other_id: int | None
    ) -> dict[str, tuple[float, ...] | None]:
        """The camera model's features before pixel noise (see :meth:`observe_tuples`)."""
        self._require_reset()
        cam = self.cameras[robot_id]
        cam.set_pose(*self._poses[robot_id])
        other = self._default_other[robot_id] if other_id is None else other_id
        box = None
        if other is not None:
            ox, oy, oh = self._poses[other]
            box = (ox, oy, oh, self._half_l, self._half_w, self._height)
        out: dict[str, tuple[float, ...] | None] = {}
        for name in objects:
            if name == "ball":
                bx, by = self._ball_xy
                out[name] = cam.ball(bx, by, self._radius, box)
            elif name == "goal":
                out[name] = cam.goal()
            elif name == "line":
                out[name] = cam.line()
            elif name == "robot":
                out[name] = None if box is None else cam.robot(*box)
            else:
                raise KeyError(f"objects: {name!r}: expected some of {OBJECTS}")
        return out

    def observe(
        self,
        robot_id: int,
        objects: Sequence[str] = OBJECTS,
        other_id: int | None = None,
    ) -> dict[str, NDArray[np.float64]]:
        """Return robot ``robot_id``'s features as float64 vectors (a NaN row = not visible).

        Args:
            robot_id: The observing robot.
            objects: Which of ball, goal, line, robot to compute.
            other_id: The robot reported as "robot"; default :meth:`default_other`.

        Returns:
            Object name -> array of shape (q,) in pixels, in the order of ``FEATURE_NAMES``.
        """
        return features_to_arrays(self.observe_tuples(robot_id, objects, other_id))

    def render(self, robot_id: int, other_ids: Sequence[int] | None = None) -> NDArray[np.uint8]:
        """Draw what robot ``robot_id``'s camera sees: a BGR uint8 frame (H, W, 3).

        Args:
            robot_id: The robot whose camera renders.
            other_ids: Robots to draw (default: every other robot).
        """
        self._require_reset()
        cam = self.cameras[robot_id]
        cam.set_pose(*self.robot_pose(robot_id))
        ids = [i for i in range(self.n_robots) if i != robot_id] if other_ids is None else other_ids
        boxes = [(*self.robot_pose(i), self._half_l, self._half_w, self._height) for i in ids]
        bx, by = self._ball_xy
        return render_frame(
            cam, ball=(bx, by, self._radius), robots=boxes, background=self._backgrounds[robot_id]
        )


_NAN_ROWS = {name: (math.nan,) * len(names) for name, names in FEATURE_NAMES.items()}


def features_to_arrays(
    feats: Mapping[str, tuple[float, ...] | None],
) -> dict[str, NDArray[np.float64]]:
    """Convert tuple features (``None`` = not visible) to float64 vectors with NaN rows."""
    return {
        name: np.array(_NAN_ROWS[name] if v is None else v, dtype=np.float64)
        for name, v in feats.items()
    }
