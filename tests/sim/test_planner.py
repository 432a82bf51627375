"""The planning teacher: a restored world replays its future, the planner outscores."""

import json

import pytest

from cvarl.shared.cli import main
from cvarl.shared.errors import ConfigError
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import make_player, play_trials, score_trials
from cvarl.sim.planner import PlannerConfig, PlanningPartner
from cvarl.sim.world import World

CONFIG = SimConfig()
#: Two validation fleet starts (the protocol's validation evaluation range) where the
#: hand-coded shooter misses: of the first 8, it scores 4 and the planner 8.
STARTS = (10_000_002, 10_000_005)


def _future(world, commands, frames):
    out = []
    for _ in range(frames):
        world.step(commands)
        out.append((world.snapshot(), world.touches()))
    return out


def test_a_restored_scratch_world_replays_the_snapshotted_future_exactly_before_contact():
    live = World(CONFIG, n_robots=2)
    live.reset(robots=[(-1.0, 0.5, 0.3), (1.0, -0.8, 2.0)], ball=(0.0, 0.0, 0.4, 0.1), seed=1)
    commands = {0: 0, 1: 1}
    _future(live, commands, 5)
    snapshot = live.snapshot()
    expected = _future(live, commands, 40)
    scratch = World(CONFIG, n_robots=2)
    scratch.reset(robots=[(0.0, 1.0, 0.0), (2.0, 0.0, 1.0)], ball=(1.0, 1.0, -0.5, 0.0))
    _future(scratch, {0: 4, 1: 2}, 30)  # a history of its own first
    scratch.restore(snapshot)
    assert scratch.snapshot() == snapshot
    got = _future(scratch, commands, 40)
    assert all(not touches for _, touches in expected)  # no contact in this stretch
    assert got == expected


def test_the_planner_scores_more_goals_than_the_hand_coded_shooter_on_the_same_starts():
    def goals(shooter):
        passer = make_player("hand-coded", "passer", CONFIG)
        return score_trials(play_trials(passer, shooter, STARTS))["goal"].successes

    hand = goals(make_player("hand-coded", "shooter", CONFIG))
    planner = PlanningPartner("shooter", CONFIG)
    planned = goals(planner)
    assert (hand, planned) == (0, 2)
    assert planner.plans > 0 and planner.rolled_frames > planner.plans * 10


def test_planner_settings_and_roles_are_checked():
    with pytest.raises(ConfigError, match="holds"):
        PlannerConfig(replan_steps=10, holds=(5,))
    with pytest.raises(ConfigError, match="horizon"):
        PlannerConfig(horizon=0)
    with pytest.raises(ConfigError, match="planner role"):
        PlanningPartner("goalie", CONFIG)


def test_fleet_eval_takes_the_planner_as_a_player(capsys):
    argv = ["sim", "fleet-eval", "--shooter", "planner", "--seed", str(STARTS[1])]
    assert main([*argv, "--trials", "1", "--json"]) == 0
    out = capsys.readouterr().out
    assert "shooter planner" in out
    assert json.loads(out.strip().splitlines()[-1])["goal"]["rate"] == 1.0
