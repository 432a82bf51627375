"""The sighted shooter: the hand-coded shooter told only what its camera has shown."""

import math

import pytest

from cvarl.shared.cli import EXIT_USAGE, main
from cvarl.shared.errors import ConfigError, UsageError
from cvarl.sim.behaviors import FORWARD_LEFT
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import make_player, play_trials
from cvarl.sim.sighted import SightedShooter
from cvarl.sim.world import World

#: Validation evaluation starts (cvarl.offboard.experiments.protocol.VALIDATION).
SEEDS = range(10_000_000, 10_000_012)


def _world(heading: float, ball=(1.0, 0.0, 0.0, 0.0)) -> World:
    world = World(SimConfig(), n_robots=1)
    world.reset(robots=[(0.0, 0.0, heading)], ball=ball, seed=1)
    return world


def test_in_view_is_the_features_visibility_and_draws_no_noise():
    facing_goal, facing_away = _world(0.0), _world(math.pi)
    assert facing_goal.in_view(0, ("ball", "goal")) == {"ball": True, "goal": True}
    assert facing_away.in_view(0, ("ball", "goal")) == {"ball": False, "goal": False}
    state = facing_goal.rng.bit_generator.state
    facing_goal.in_view(0)
    assert facing_goal.rng.bit_generator.state == state  # no pixel noise drawn
    features = facing_goal.observe_tuples(0, ("ball", "goal"))
    assert {k: v is not None for k, v in features.items()} == {"ball": True, "goal": True}


def test_before_it_has_seen_the_goal_it_turns_to_look():
    shooter = SightedShooter()
    shooter.reset(0)
    away = _world(math.pi, ball=(-1.0, 0.0, 0.0, 0.0))  # the ball ahead, the goal behind
    assert shooter.act(away, 0) == FORWARD_LEFT
    assert not shooter.goal_seen


def test_a_ball_out_of_view_is_believed_rolled_on_from_its_last_sighting():
    shooter = SightedShooter()
    shooter.reset(0)
    world = _world(0.0, ball=(1.0, 0.0, 0.3, 0.0))
    shooter.act(world, 0)
    decel, dt = SimConfig().ball.rolling_decel_mps2, 1.0 / SimConfig().physics.control_hz
    x, y, vx, _ = shooter.believed_ball(30)
    t = 30 * dt
    assert x == pytest.approx(1.0 + 0.3 * t - 0.5 * decel * t * t)
    assert y == 0.0 and vx == pytest.approx(0.3 - decel * t)


def test_knowing_less_it_scores_no_more_than_the_true_state_shooter():
    config = SimConfig()
    scores = {}
    for name in ("hand-coded", "sighted"):
        passer = make_player("hand-coded", "passer", config)
        shooter = make_player(name, "shooter", config)
        scores[name] = sum(r.goal for r in play_trials(passer, shooter, SEEDS, config=config))
    assert scores["sighted"] <= scores["hand-coded"]
    assert scores["hand-coded"] >= 2  # the trials have goals to lose


def test_only_the_shooter_has_a_sighted_player_and_searches_are_checked(capsys):
    with pytest.raises(UsageError, match="only the shooter"):
        make_player("sighted", "passer", SimConfig())
    assert main(["sim", "fleet-eval", "--passer", "sighted", "--trials", "1"]) == EXIT_USAGE
    assert "passer 'sighted': only the shooter has a sighted player" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="search: expected one of"):
        SightedShooter(search="spin")
