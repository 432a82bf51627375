"""The teacher held by an action rule decides exactly where the rule decides."""

import math

import pytest
from bundle_factory import random_estimator

from cvarl.shared.errors import ConfigError
from cvarl.shared.policy import HoldConfig
from cvarl.sim.behaviors import make_behavior
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import make_player, play_trials
from cvarl.sim.held_teacher import ActionRule, HeldTeacherPartner

CONFIG = SimConfig()
SEEDS = range(500, 506)
SHOOTER_MODELS = (random_estimator("ball", seed=1, n=3), random_estimator("goal", seed=2))


def _held(rule):
    return HeldTeacherPartner(make_behavior("shooter", CONFIG), rule, SHOOTER_MODELS, width_px=640)


def test_deciding_every_frame_plays_the_free_controller_trial_for_trial():
    passer = make_player("hand-coded", "passer", CONFIG)
    free = play_trials(passer, make_player("hand-coded", "shooter", CONFIG), SEEDS)
    held = _held(ActionRule("every frame", HoldConfig(enabled=False)))
    again = play_trials(make_player("hand-coded", "passer", CONFIG), held, SEEDS)
    assert again == free
    assert held.decisions == held.frames == sum(r.steps for r in free)


def test_a_fixed_hold_asks_the_controller_once_per_held_stretch():
    held = _held(ActionRule("fixed 3", HoldConfig(cap_steps=3, rule="fixed")))
    results = play_trials(make_player("hand-coded", "passer", CONFIG), held, SEEDS)
    assert held.frames == sum(r.steps for r in results)
    assert held.decisions == sum(math.ceil(r.steps / 3) for r in results)


def test_a_state_key_decides_at_least_as_often_as_its_cap_allows():
    held = _held(ActionRule("3-bin, cap 5", HoldConfig(cap_steps=5), key="three_bin"))
    results = play_trials(make_player("hand-coded", "passer", CONFIG), held, SEEDS)
    cap_only = sum(math.ceil(r.steps / 5) for r in results)
    assert cap_only < held.decisions < held.frames  # the key re-decided, but not always


def test_a_state_rule_without_a_key_and_a_tile_key_without_tiles_are_refused():
    with pytest.raises(ConfigError, match="the state rule needs a key"):
        ActionRule("today", HoldConfig(cap_steps=15))
    with pytest.raises(ConfigError, match="the tiles key needs a tile coding"):
        _held(ActionRule("tiles", HoldConfig(cap_steps=15), key="tiles"))
