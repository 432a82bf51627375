"""The hand-coded shooter told only what its camera has shown it: a teacher a camera can copy.

The true-state shooter (:class:`~cvarl.sim.behaviors.Kicker`) knows where the goal is
from the first frame and where the ball is when it is out of view. A robot knows neither:
at the fleet game's start the goal is in the shooter's 67-degree view in about one trial
in seven. :class:`SightedShooter` plays the same controller on a belief built only from
what its camera has shown:

- the **ball** where it was last seen, rolled on at the ball's constant deceleration
  while it is out of view (a robot can keep that from its canonical state and its own
  motion); before it is ever seen, the robot turns to look for it;
- the **goal** once it has been seen this trial (it does not move); until then the robot
  turns to look for it (``search="turn"``) or drives at the ball (``search="ball"``).
  ``search="given"`` gives it the goal from the start, as the true-state shooter has it:
  a diagnostic that leaves only the ball's sightings to cost goals.

Its own pose it takes from the world, as a robot knows its own motion. Sightings are the
camera model's (:meth:`~cvarl.sim.world.World.in_view`), asked without drawing pixel noise.
The gap between this player and the true-state shooter on the same trials is what the
robot's view costs the teacher; a student copying from the camera view can at best
recover this player's goals.
"""

from __future__ import annotations

from cvarl.shared.belief import roll_ahead
from cvarl.shared.errors import ConfigError
from cvarl.sim.behaviors import FORWARD_LEFT, make_behavior, steer_to
from cvarl.sim.config import SimConfig
from cvarl.sim.world import World

__all__ = ["SEARCHES", "SightedShooter"]

#: What the shooter does before it has seen the goal: turn to look, drive at the ball, or
#: nothing, the goal given from the start (a diagnostic).
SEARCHES = ("turn", "ball", "given")


class SightedShooter:
    """The true-state shooter on a belief of what its camera has shown (module docstring).

    Args:
        config: The simulator's settings (the ball's deceleration, the frame rate).
        search: Before the goal is seen: ``turn`` (forward-left until it comes into view)
            or ``ball`` (drive at the believed ball); ``given``: the goal is known from
            the start.

    Raises:
        ConfigError: If ``search`` is not one of :data:`SEARCHES`.
    """

    def __init__(self, config: SimConfig | None = None, *, search: str = "turn") -> None:
        if search not in SEARCHES:
            raise ConfigError(f"search: expected one of {SEARCHES}, got {search!r}")
        self.config = config or SimConfig()
        self.search = search
        self._kicker = make_behavior("shooter", self.config)
        self._dt_s = 1.0 / self.config.physics.control_hz
        self._decel = self.config.ball.rolling_decel_mps2
        self._ball: tuple[float, float, float, float] | None = None
        self._ball_step = 0
        self.goal_seen = False

    def reset(self, seed: int) -> None:
        """Start a trial: nothing seen yet."""
        self._kicker.reset(seed)
        self._ball, self._ball_step = None, 0
        self.goal_seen = self.search == "given"

    def believed_ball(self, step: int) -> tuple[float, float, float, float] | None:
        """Return where the shooter believes the ball is at ``step`` (``None``: never seen)."""
        if self._ball is None:
            return None
        return roll_ahead(self._ball, (step - self._ball_step) * self._dt_s, self._decel)

    def act(self, world: World, robot: int) -> int:
        """Return the controller's action on the belief, or a search action."""
        truth = world.truth(robot)
        seen = world.in_view(robot, ("ball", "goal"))
        step = int(truth["step"])
        if seen["ball"]:
            self._ball, self._ball_step = tuple(truth["ball"]), step
        self.goal_seen = self.goal_seen or seen["goal"]
        ball = self.believed_ball(step)
        if ball is None:
            return FORWARD_LEFT
        if not self.goal_seen:
            return FORWARD_LEFT if self.search == "turn" else steer_to(truth["pose"], *ball[:2])
        return self._kicker.act({**truth, "ball": ball})
