"""The simulator's configuration: sizes, speeds, camera and start distributions, in SI units.

Every default below comes from the RoboCup-97 middle-size league (MSL) that the paper's
robots played in (Uchibe et al. 1998), from the paper itself, or is a guess; each field's
comment says which. Coordinates: the field's centre is the origin, x points along the
field towards the (only) goal at x = +length_m / 2, y points left, z up; headings are
counter-clockwise from +x in radians.

All classes are frozen, keyword-only dataclasses validated on construction, loadable from
TOML with :func:`cvarl.shared.config.load_toml`::

    from cvarl.shared.config import load_toml
    from cvarl.sim.config import SimConfig
    config = load_toml("deploy/sim.toml", SimConfig)

Start distributions (:class:`ShootStarts`, :class:`PassStarts`) are data: each range is a
``(lo, hi)`` pair sampled uniformly; an ``easy`` and a ``default`` instance are interpolated
field by field by the difficulty d in [0, 1] (:func:`interpolate_starts`), so d = 0 starts
near the goal (or the receiver) and d = 1 is the default task.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TypeVar

from cvarl.shared.errors import ConfigError

__all__ = [
    "RECEIVER_BEHAVIORS",
    "BallConfig",
    "CameraConfig",
    "CollectConfig",
    "EnvConfig",
    "FieldConfig",
    "PassStarts",
    "PhysicsConfig",
    "RobotConfig",
    "ShootStarts",
    "SimConfig",
    "StartsConfig",
    "interpolate_starts",
]

Range = tuple[float, float]
#: Behaviours the Pass task's receiver may have (names in cvarl.sim.behaviors.BEHAVIORS).
RECEIVER_BEHAVIORS = ("patrol", "crossing", "random_walk", "stationary", "move_to_ball")


def _positive(key: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{key}: expected > 0, got {value!r}")


def _non_negative(key: str, value: float) -> None:
    if not value >= 0:
        raise ConfigError(f"{key}: expected >= 0, got {value!r}")


def _range(key: str, value: object) -> None:
    if not (isinstance(value, tuple) and len(value) == 2 and value[0] <= value[1]):
        raise ConfigError(f"{key}: expected a pair [lo, hi] with lo <= hi, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class FieldConfig:
    """The field, its walls, the goal and the white lines."""

    #: RoboCup-97 MSL rules: 8.22 m x 4.575 m playing area.
    length_m: float = 8.22
    width_m: float = 4.575
    #: RoboCup-97 MSL rules: walls 0.5 m high all round.
    wall_height_m: float = 0.5
    #: Leg of the 45-degree corner panels (the rules have them; their size is a guess).
    corner_m: float = 0.2
    #: RoboCup-97 MSL rules: goal 1.5 m wide, 0.5 m high. One goal only (the paper's task).
    goal_width_m: float = 1.5
    goal_height_m: float = 0.5
    #: Goal depth behind the goal line: a guess.
    goal_depth_m: float = 0.45
    #: White line width: a guess (MSL lines are 5 cm later on).
    line_width_m: float = 0.05
    #: White floor lines (x0, y0, x1, y1) in metres. Default: the goal line along the goal
    #: end (the observed "line"), then the halfway line; they are absolute coordinates of the
    #: default field, so set them again when changing its size.
    lines_m: tuple[tuple[float, float, float, float], ...] = (
        (4.085, -2.2875, 4.085, 2.2875),
        (0.0, -2.2875, 0.0, 2.2875),
    )
    #: Index into ``lines_m`` of the line the robots report as the "line" object.
    observed_line: int = 0

    def __post_init__(self) -> None:
        for key in ("length_m", "width_m", "wall_height_m", "goal_width_m", "goal_height_m"):
            _positive(f"field.{key}", getattr(self, key))
        for key in ("goal_depth_m", "line_width_m"):
            _positive(f"field.{key}", getattr(self, key))
        _non_negative("field.corner_m", self.corner_m)
        if self.goal_width_m + 2 * self.corner_m >= self.width_m:
            raise ConfigError(
                f"field.goal_width_m: {self.goal_width_m} plus two corner panels does not fit "
                f"the field width {self.width_m}; make the goal narrower"
            )
        lines = tuple(tuple(float(v) for v in line) for line in self.lines_m)
        if not lines or any(len(line) != 4 for line in lines):
            raise ConfigError(
                f"field.lines_m: expected [[x0, y0, x1, y1], ...], got {self.lines_m}"
            )
        object.__setattr__(self, "lines_m", lines)
        hl, hw = self.length_m / 2, self.width_m / 2
        for i, (x0, y0, x1, y1) in enumerate(lines):
            if max(abs(x0), abs(x1)) > hl or max(abs(y0), abs(y1)) > hw:
                raise ConfigError(
                    f"field.lines_m[{i}]: ({x0}, {y0}, {x1}, {y1}) leaves the "
                    f"{self.length_m} x {self.width_m} m field; keep |x| <= {hl}, |y| <= {hw}"
                )
        if not 0 <= self.observed_line < len(lines):
            raise ConfigError(
                f"field.observed_line: expected 0..{len(lines) - 1}, got {self.observed_line}"
            )


@dataclass(frozen=True, kw_only=True)
class BallConfig:
    """The ball: a red sphere rolling on carpet."""

    #: "A red ball of about 0.2 m" (issue; a FIFA size-4/5 football).
    radius_m: float = 0.1
    #: Size-5 football mass, about 0.43 kg: a guess for the paper's ball.
    mass_kg: float = 0.43
    #: Rolling resistance as a constant deceleration: a guess, on the low side of carpet
    #: (about 0.005 of g, a firm ball on a short pile). At 0.15 m/s^2 (the first guess) a
    #: shooting ball had mostly stopped by the time the robot reached it: the hand-coded
    #: shooter with its prediction of the ball turned off scored 88.5%, so the task did not
    #: test what the paper's does, coping with a ball that is still rolling.
    rolling_decel_mps2: float = 0.05
    #: Coefficient of restitution against walls and robots: a guess.
    elasticity: float = 0.6
    friction: float = 0.3
    #: The ball is put back at rest below this speed.
    rest_speed_mps: float = 0.005

    def __post_init__(self) -> None:
        for key in ("radius_m", "mass_kg"):
            _positive(f"ball.{key}", getattr(self, key))
        for key in ("rolling_decel_mps2", "friction", "rest_speed_mps"):
            _non_negative(f"ball.{key}", getattr(self, key))
        if not 0 <= self.elasticity <= 1:
            raise ConfigError(f"ball.elasticity: expected 0..1, got {self.elasticity}")


@dataclass(frozen=True, kw_only=True)
class RobotConfig:
    """A car-like robot with 4-wheel steering driven by u = [v, phi], v, phi in {-1, 0, 1}.

    With front and rear wheels steered by +phi and -phi, the yaw rate is
    ``2 * speed * tan(phi * max_steer_rad) / wheelbase_m``; a stopped robot cannot turn.
    """

    #: "Robot footprint about 0.45 m" (issue; MSL-97 allows 2025 cm^2).
    length_m: float = 0.45
    width_m: float = 0.40
    #: Body height, the yellow plate the others see: a guess (MSL-97 allows up to 0.8 m).
    height_m: float = 0.4
    #: Top speed at |v| = 1: a guess for a 1990s radio-controlled car base.
    max_speed_mps: float = 0.6
    #: Steering angle at |phi| = 1: a guess.
    max_steer_rad: float = math.radians(30.0)
    #: Wheelbase: a guess.
    wheelbase_m: float = 0.35
    #: Elasticity and friction of the body against the ball: guesses.
    elasticity: float = 0.5
    friction: float = 0.3

    def __post_init__(self) -> None:
        for key in ("length_m", "width_m", "height_m", "max_speed_mps", "wheelbase_m"):
            _positive(f"robot.{key}", getattr(self, key))
        if not 0 <= self.max_steer_rad < math.pi / 2:
            raise ConfigError(f"robot.max_steer_rad: expected 0..pi/2, got {self.max_steer_rad}")
        if not 0 <= self.elasticity <= 1:
            raise ConfigError(f"robot.elasticity: expected 0..1, got {self.elasticity}")

    def yaw_rate(self, v: float, phi: float) -> float:
        """Return the yaw rate (rad/s) of the command u = [v, phi] (class docstring)."""
        return 2.0 * v * self.max_speed_mps * math.tan(phi * self.max_steer_rad) / self.wheelbase_m


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    """The onboard pinhole camera (one per robot)."""

    #: "Camera 0.4-0.6 m high" (issue): 0.6 m. Not 0.5 m: at the goal's own height the
    #: goal's top corners sit on the horizon row for every pose, so two features are always
    #: equal and their prediction-error covariance is singular (log|R| = -inf).
    height_m: float = 0.6
    #: Forward offset of the camera from the robot's centre: a guess (mast at the centre).
    offset_m: float = 0.0
    #: The paper, §5.2: "the tilt angle is about -26 deg"; positive here means down.
    tilt_down_rad: float = math.radians(26.0)
    #: The paper, §5.2: horizontal and vertical visual angles about 67 and 60 degrees.
    hfov_rad: float = math.radians(67.0)
    vfov_rad: float = math.radians(60.0)
    #: Image size (issue default).
    width_px: int = 640
    height_px: int = 480
    #: Standard deviation of Gaussian noise added to every visible feature; 0 = none.
    noise_px: float = 0.0
    #: Near clipping distance along the optical axis.
    near_m: float = 0.02

    def __post_init__(self) -> None:
        for key in ("height_m", "width_px", "height_px", "near_m"):
            _positive(f"camera.{key}", getattr(self, key))
        for key in ("hfov_rad", "vfov_rad"):
            value = getattr(self, key)
            if not 0 < value < math.pi:
                raise ConfigError(f"camera.{key}: expected 0..pi, got {value}")
        _non_negative("camera.noise_px", self.noise_px)
        if not -math.pi / 2 < self.tilt_down_rad < math.pi / 2:
            raise ConfigError(
                f"camera.tilt_down_rad: expected -pi/2..pi/2, got {self.tilt_down_rad}"
            )


@dataclass(frozen=True, kw_only=True)
class PhysicsConfig:
    """Control rate and physics sub-steps."""

    #: The paper's video rate, 30 Hz: one action and one observation per control step.
    control_hz: float = 30.0
    #: pymunk sub-steps per control step (3 keeps a 3 m/s ball from tunnelling a wall).
    substeps: int = 3
    #: A ball touching a wall outside the goal mouth ends play ("ball_out").
    ball_out_on_wall: bool = True

    def __post_init__(self) -> None:
        _positive("physics.control_hz", self.control_hz)
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ConfigError(f"physics.substeps: expected an integer >= 1, got {self.substeps!r}")


@dataclass(frozen=True, kw_only=True)
class ShootStarts:
    """Shooting starts, in the goal's frame (origin at the goal-mouth centre, +x into the field).

    The ball starts at ``ball_distance_m`` from the goal centre at bearing
    ``ball_bearing_rad`` (sign random) off the goal axis, rolling across the robot's view at
    ``ball_speed_mps`` in a direction ``ball_cross_rad`` off the perpendicular to the
    robot->goal line, towards the robot's side ("passed back"). The robot starts
    ``robot_behind_m`` behind the ball on the goal->ball line, shifted sideways by
    ``robot_side_m``, heading at the ball with an error ``heading_error_rad``.

    On these defaults the ball is still rolling at 0.14 m/s (median) when the hand-coded
    shooter first touches it; the shooter scores 98.6% on 500 starts, and 45.6% with its
    prediction of the ball turned off (it then drives at where the ball is now).
    """

    ball_distance_m: Range = (1.2, 2.2)
    ball_bearing_rad: Range = (0.0, 0.45)
    ball_speed_mps: Range = (0.15, 0.3)
    ball_cross_rad: Range = (-0.6, 0.3)
    robot_behind_m: Range = (0.8, 1.3)
    robot_side_m: Range = (-0.4, 0.4)
    heading_error_rad: Range = (-0.35, 0.35)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _range(f"starts.shoot.{f.name}", getattr(self, f.name))


@dataclass(frozen=True, kw_only=True)
class PassStarts:
    """Passing starts: the receiver ahead, the ball between, in the receiver's frame.

    The receiver stands at ``receiver_distance_m`` from the learner; the ball lies at
    ``ball_fraction`` of the way from the learner to the receiver, offset sideways by
    ``ball_side_m`` and rolling at ``ball_speed_mps`` in a random direction; the learner
    heads at the ball with an error ``heading_error_rad``.
    """

    receiver_distance_m: Range = (1.8, 2.8)
    ball_fraction: Range = (0.2, 0.35)
    ball_side_m: Range = (-0.3, 0.3)
    ball_speed_mps: Range = (0.0, 0.15)
    heading_error_rad: Range = (-0.35, 0.35)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _range(f"starts.pass.{f.name}", getattr(self, f.name))


@dataclass(frozen=True, kw_only=True)
class StartsConfig:
    """Easy (difficulty 0) and default (difficulty 1) start distributions per task."""

    shoot_easy: ShootStarts = field(
        default_factory=lambda: ShootStarts(
            ball_distance_m=(0.5, 0.7),
            ball_bearing_rad=(0.0, 0.1),
            ball_speed_mps=(0.0, 0.05),
            robot_behind_m=(0.35, 0.5),
            robot_side_m=(-0.05, 0.05),
            heading_error_rad=(-0.05, 0.05),
        )
    )
    shoot_default: ShootStarts = field(default_factory=ShootStarts)
    pass_easy: PassStarts = field(
        default_factory=lambda: PassStarts(
            receiver_distance_m=(0.9, 1.1),
            ball_fraction=(0.4, 0.5),
            ball_side_m=(-0.05, 0.05),
            ball_speed_mps=(0.0, 0.02),
            heading_error_rad=(-0.05, 0.05),
        )
    )
    pass_default: PassStarts = field(default_factory=PassStarts)


@dataclass(frozen=True, kw_only=True)
class EnvConfig:
    """Episode settings of the Gymnasium envs."""

    #: Truncate after this many control steps (30 s at 30 Hz).
    max_steps: int = 900
    #: The receiver's scripted behaviour in the Pass task (see cvarl.sim.behaviors).
    receiver_behavior: str = "patrol"

    def __post_init__(self) -> None:
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ConfigError(f"env.max_steps: expected an integer >= 1, got {self.max_steps!r}")
        if self.receiver_behavior not in RECEIVER_BEHAVIORS:
            raise ConfigError(
                f"env.receiver_behavior: expected one of {RECEIVER_BEHAVIORS}, "
                f"got {self.receiver_behavior!r}"
            )


@dataclass(frozen=True, kw_only=True)
class CollectConfig:
    """Data collection for CVA identification (:func:`cvarl.sim.collect.collect`)."""

    #: An episode resets the world after this many steps (or on a goal or ball_out).
    episode_steps: int = 200
    #: The ball is re-launched after resting this many steps (keeps its dynamics excited).
    relaunch_after_rest_steps: int = 20
    #: Speed of a re-launch or of the ball at an episode start.
    launch_speed_mps: Range = (0.2, 0.8)
    #: Ball start distance ahead of the learner.
    ball_ahead_m: Range = (0.6, 2.0)

    def __post_init__(self) -> None:
        for key in ("episode_steps", "relaunch_after_rest_steps"):
            value = getattr(self, key)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"collect.{key}: expected an integer >= 1, got {value!r}")
        _range("collect.launch_speed_mps", self.launch_speed_mps)
        _range("collect.ball_ahead_m", self.ball_ahead_m)


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Everything the simulator needs, one table per part."""

    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    ball: BallConfig = dataclasses.field(default_factory=BallConfig)
    robot: RobotConfig = dataclasses.field(default_factory=RobotConfig)
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    physics: PhysicsConfig = dataclasses.field(default_factory=PhysicsConfig)
    starts: StartsConfig = dataclasses.field(default_factory=StartsConfig)
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    collect: CollectConfig = dataclasses.field(default_factory=CollectConfig)

    def with_receiver(self, behavior: str) -> SimConfig:
        """Return these settings with the Pass task's receiver ``behavior``.

        Raises:
            ConfigError: If ``behavior`` is not one of :data:`RECEIVER_BEHAVIORS`.
        """
        return dataclasses.replace(
            self, env=dataclasses.replace(self.env, receiver_behavior=behavior)
        )


S = TypeVar("S", ShootStarts, PassStarts)


def interpolate_starts(easy: S, default: S, difficulty: float) -> S:
    """Interpolate two start distributions field by field.

    Args:
        easy: The distribution at difficulty 0.
        default: The distribution at difficulty 1.
        difficulty: d in [0, 1].

    Returns:
        A distribution whose every range is ``easy + d * (default - easy)``.

    Raises:
        ConfigError: If ``difficulty`` is outside [0, 1].
    """
    if not 0.0 <= difficulty <= 1.0:
        raise ConfigError(f"options.difficulty: expected 0..1, got {difficulty!r}")
    values = {}
    for f in dataclasses.fields(easy):
        (e_lo, e_hi), (d_lo, d_hi) = getattr(easy, f.name), getattr(default, f.name)
        values[f.name] = (e_lo + difficulty * (d_lo - e_lo), e_hi + difficulty * (d_hi - e_hi))
    return type(easy)(**values)
