"""Fleet trials in one process: the fleet's game with each robot's policy, with intervals.

``cvarl sim fleet-eval`` scores a passer and a shooter, each a model bundle (its greedy
policy on that robot's own camera features, as the robot runs it), the hand-coded
controller on true state, the planning teacher on true state (:mod:`cvarl.sim.planner`),
or the exploring policy (random actions held 0.2-1.5 s, what a
robot without a model does), on the fleet's trials: the fleet game's start draw, world and
referee (:mod:`cvarl.sim.fleet_game`), stepped in lockstep. It runs in this process, with
no agent processes, serial links or rendered frames: a bundle acts on the camera model's
features, where a fleet agent extracts them from rendered frames (``cvarl demo`` runs
those). Each rate comes with its Wilson 95% interval.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.bundle import read_bundle
from cvarl.shared.errors import BundleError, ConfigError, UsageError
from cvarl.shared.explore import Explorer
from cvarl.sim.behaviors import make_behavior
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet import TrialResult
from cvarl.sim.fleet_game import BehaviorPartner, FleetStarts, Partner, PolicyPartner
from cvarl.sim.planner import PlanningPartner
from cvarl.sim.referee import Call, Referee
from cvarl.sim.sighted import SightedShooter
from cvarl.sim.world import World

__all__ = [
    "PLAYER_KINDS",
    "ExplorerPartner",
    "FrameHook",
    "Rate",
    "make_player",
    "play_trials",
    "score_trials",
    "wilson_interval",
]

#: ``play_trials``'s per-frame hook: (trial, world, commands or None, calls).
FrameHook = Callable[[int, World, "dict[int, int] | None", "list[Call]"], None]
#: Players by name; anything else is a bundle file.
PLAYER_KINDS = ("hand-coded", "explore", "planner", "sighted")
_Z95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, z: float = _Z95) -> tuple[float, float]:
    """Return the Wilson score interval of a binomial rate (95% by default).

    Raises:
        ValueError: If ``trials`` < 1 or ``successes`` is outside 0..trials.
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(
            f"wilson_interval: expected 0 <= successes <= trials, trials >= 1; got "
            f"{successes} of {trials}"
        )
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class Rate:
    """A success rate with its Wilson 95% interval.

    Attributes:
        successes: Trials that succeeded.
        trials: Trials run.
    """

    successes: int
    trials: int

    @property
    def rate(self) -> float:
        """Successes / trials."""
        return self.successes / self.trials

    @property
    def interval(self) -> tuple[float, float]:
        """The Wilson 95% interval."""
        return wilson_interval(self.successes, self.trials)

    def apart_from(self, other: Rate) -> bool:
        """Whether the two 95% intervals do not overlap."""
        (lo, hi), (other_lo, other_hi) = self.interval, other.interval
        return lo > other_hi or other_lo > hi

    def __str__(self) -> str:
        lo, hi = self.interval
        return f"{self.rate:.0%} ({lo:.0%}-{hi:.0%})"


class ExplorerPartner:
    """The exploring policy: random actions held 0.2-1.5 s (an agent with no model).

    Args:
        seed: Seeds the actions (each trial reseeds from it and the trial's seed).
    """

    def __init__(self, seed: int = 0) -> None:
        self._seed = seed
        self._explorer = Explorer(np.random.default_rng(seed), 0.2, 1.5, len(ACTION_TABLE))

    def reset(self, seed: int) -> None:
        """Start a trial's holds."""
        rng = np.random.default_rng((self._seed, seed))
        self._explorer = Explorer(rng, 0.2, 1.5, len(ACTION_TABLE))

    def act(self, world: World, robot: int) -> int:
        """The held random action at the world's time."""
        return self._explorer.act(world.steps / world.config.physics.control_hz)


def make_player(
    spec: str, role: str, config: SimConfig, seed: int = 0, *, trial_steps: int = 450
) -> Partner:
    """Return the player a name or a bundle file stands for.

    Args:
        spec: ``hand-coded``, ``explore``, ``planner`` (the planning teacher on true state,
            :mod:`cvarl.sim.planner`), ``sighted`` (the hand-coded shooter told only what
            its camera has shown, :mod:`cvarl.sim.sighted`; the shooter only), or the
            path of a model bundle.
        role: ``passer`` or ``shooter`` (whose hand-coded controller or planner).
        config: The simulator's settings.
        seed: Seeds the explorer and a bundle's tie-breaking.
        trial_steps: The trial's length (the planner's rollouts time out with it).

    Raises:
        UsageError: If ``spec`` is ``sighted`` for the passer (``cvarl`` exits 2).
        ConfigError: If ``spec`` is neither a player kind nor a readable bundle.
    """
    if spec == "hand-coded":
        return BehaviorPartner(make_behavior(role, config))
    if spec == "explore":
        return ExplorerPartner(seed)
    if spec == "planner":
        return PlanningPartner(role, config, trial_steps=trial_steps)
    if spec == "sighted":
        if role != "shooter":
            raise UsageError(
                f"{role} 'sighted': only the shooter has a sighted player; pick one of "
                f"{[kind for kind in PLAYER_KINDS if kind != 'sighted']} or a model bundle file"
            )
        return SightedShooter(config)
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(f"{role} {spec!r}: expected one of {PLAYER_KINDS} or a model bundle file")
    try:
        return PolicyPartner(read_bundle(path), seed=seed)
    except (OSError, BundleError) as err:
        raise ConfigError(f"{role} {spec}: not a readable model bundle ({err})") from err


def play_trials(
    passer: Partner,
    shooter: Partner,
    seeds: Iterable[int],
    *,
    config: SimConfig | None = None,
    trial_steps: int = 450,
    on_frame: FrameHook | None = None,
) -> list[TrialResult]:
    """Play one fleet trial per seed; return what happened in each.

    Args:
        passer: The passer's player.
        shooter: The shooter's player.
        seeds: Start seeds (the fleet game's draw: a fleet trial of a seed starts alike),
            read one at a time as the trials go.
        config: The simulator's settings.
        trial_steps: Steps before a trial times out.
        on_frame: Called at every frame of every trial with (trial index, world, the
            commands the robots apply from this frame or ``None`` on a trial's last frame,
            the calls of the step that led to this frame), as the robots' streams see it.
    """
    config = config or SimConfig()
    world = World(config, n_robots=2)
    starts = FleetStarts(config)
    referee = Referee(0, 1, trial_steps=trial_steps)
    names = ("passer", "shooter")
    results = []
    for trial, seed in enumerate(seeds):
        start = starts.draw(seed)
        world.reset(robots=start.poses(0), ball=start.ball, seed=start.seed)
        referee.reset()
        passer.reset(seed)
        shooter.reset(seed)
        events: list[tuple[int, str, str]] = []
        steps = 0
        calls: list[Call] = []
        while True:
            commands = {0: passer.act(world, 0), 1: shooter.act(world, 1)}
            if on_frame is not None:
                on_frame(trial, world, commands, calls)
            ball_before = world.ball_state()
            step_events = world.step(commands)
            steps += 1
            calls = referee.judge(world, step_events, ball_before, commands)
            events += [(steps, names[c.robot], c.event) for c in calls]
            if any(c.ends_trial for c in calls):
                break
        if on_frame is not None:
            on_frame(trial, world, None, calls)  # the frame that shows the end
        results.append(
            TrialResult(
                seed=seed,
                passed=referee.passed,
                goal=any(e[2] == "goal" for e in events),
                steps=steps,
                events=tuple(events),
            )
        )
    return results


def score_trials(
    results: Sequence[TrialResult], figures: Sequence[str] = ("passed", "goal")
) -> dict[str, Rate]:
    """Return each figure of a run of trials (a :class:`TrialResult` flag) as a :class:`Rate`.

    Args:
        results: The trials.
        figures: Which flags: ``passed``, ``goal``, ``pass_and_shoot``.

    Raises:
        ValueError: If there are no trials.
    """
    if not results:
        raise ValueError("score_trials: expected at least one trial")
    return {key: Rate(sum(bool(getattr(r, key)) for r in results), len(results)) for key in figures}
