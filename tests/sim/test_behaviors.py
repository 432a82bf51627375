import itertools
import math

import gymnasium as gym
import pytest

import cvarl.sim  # noqa: F401
from cvarl.shared.errors import ConfigError
from cvarl.sim.behaviors import (
    BEHAVIORS,
    Kicker,
    MoveToBall,
    Patrol,
    RandomHeld,
    make_behavior,
    play_episode,
)
from cvarl.sim.config import EnvConfig, SimConfig
from cvarl.sim.world import World


def score(name, episodes=500, max_steps=900, env_id="cvarl/Shoot-v0", first_seed=0):
    env = gym.make(env_id, config=SimConfig(env=EnvConfig(max_steps=max_steps)))
    policy = make_behavior(name)
    goals = 0
    for seed in range(first_seed, first_seed + episodes):
        reward, _ = play_episode(env, policy, seed)
        goals += reward == 1.0
    return goals / episodes


def test_hand_coded_shooter_scores_at_least_95_percent_and_do_nothing_is_the_floor():
    # Doing nothing, the world is still once the ball stops (within 6 s): 200 steps decide it.
    shooter, floor = score("shooter"), score("do_nothing", max_steps=200)
    print(f"\non 500 default starts: shooter {shooter:.1%}, do-nothing {floor:.1%}")
    assert shooter >= 0.95
    assert floor < 0.2


def test_the_shooting_ball_is_still_rolling_so_a_shooter_must_predict_it():
    # The paper's point: the current view of a rolling ball is not enough. A shooter that
    # takes the ball as stopping at once drives at where it is now. Measured on 500
    # starts: 45.6% against the predicting shooter's 98.6%.
    env = gym.make("cvarl/Shoot-v0", config=SimConfig(env=EnvConfig(max_steps=900)))
    reactive = Kicker("goal", decel_mps2=1e9)
    goals = sum(play_episode(env, reactive, seed)[0] == 1.0 for seed in range(200))
    assert goals / 200 < 0.65


def test_passer_reaches_the_ceiling_on_the_table2_starts_and_do_nothing_never_passes():
    # The Table 2 evaluation starts (seeds from 10_000_000, a 450-step timeout) with the
    # default patrolling receiver. Measured on 300 such starts: passer 98%, do-nothing 0%.
    kw = {"episodes": 200, "max_steps": 450, "env_id": "cvarl/Pass-v0", "first_seed": 10_000_000}
    passer, floor = score("passer", **kw), score("do_nothing", **kw)
    print(f"\non 200 default pass starts: passer {passer:.1%}, do-nothing {floor:.1%}")
    assert passer >= 0.93
    assert floor < 0.03


def test_patrol_drives_to_and_fro_with_a_seeded_leg():
    patrol = Patrol(leg_steps=(5, 5))
    patrol.reset(3)
    actions = [patrol.act() for _ in range(40)]
    changes = [i for i in range(1, 40) if actions[i] != actions[i - 1]]
    assert set(actions) == {0, 4}  # forward and backward only
    assert all(b - a == 5 for a, b in itertools.pairwise(changes))
    again = Patrol(leg_steps=(5, 5))
    again.reset(3)
    assert [again.act() for _ in range(40)] == actions
    with pytest.raises(ConfigError, match="leg_steps"):
        Patrol(leg_steps=(4, 2))


@pytest.mark.parametrize("name", sorted(BEHAVIORS))
def test_every_behaviour_returns_valid_actions(name):
    world = World(n_robots=2)
    world.reset(robots=[(0.0, 0.0, 0.0), (1.5, 1.0, 3.0)], ball=(1.0, 0.2, 0.1, 0.0))
    agent = make_behavior(name)
    agent.reset(0)
    for _ in range(100):
        action = agent.act(world.truth(0))
        assert 0 <= action < 7
        world.step({0: action})


def test_random_held_is_seeded_and_holds():
    a, b = RandomHeld(hold_steps=(4, 4)), RandomHeld(hold_steps=(4, 4))
    a.reset(11)
    b.reset(11)
    seq = [a.act() for _ in range(40)]
    assert seq == [b.act() for _ in range(40)]
    assert all(len(set(seq[i : i + 4])) == 1 for i in range(0, 40, 4))
    with pytest.raises(ConfigError, match="hold_steps"):
        RandomHeld(hold_steps=(0, 3))


def test_move_to_ball_reaches_the_ball():
    world = World(n_robots=1)
    world.reset(robots=[(-2.0, -1.0, 1.5)], ball=(0.5, 0.5, 0.0, 0.0))
    agent = MoveToBall()
    touched = False
    for _ in range(300):
        touched |= 0 in world.step({0: agent.act(world.truth(0))}).touches
    assert touched


def test_passer_sends_the_ball_rolling_to_the_other_robot():
    world = World(n_robots=2)
    world.reset(robots=[(-2.0, 0.0, 0.0), (1.0, 0.0, math.pi)], ball=(-1.2, 0.3, 0.0, 0.0))
    passer = make_behavior("passer")
    arrived = None
    for _ in range(600):
        events = world.step({0: passer.act(world.truth(0))})
        if 1 in events.touches:
            arrived = world.ball_state()
            break
    assert arrived is not None
    assert math.hypot(arrived[2], arrived[3]) > 0.05  # still rolling when it arrives


def test_unknown_behaviour():
    with pytest.raises(ConfigError, match="expected one of"):
        make_behavior("dribbler")


def test_passer_is_not_fooled_into_backing_off_by_a_stop_it_did_not_choose():
    env = gym.make("cvarl/Pass-v0", config=SimConfig(env=EnvConfig(receiver_behavior="stationary")))
    _, info = env.reset(seed=1)
    told, untold = make_behavior("passer"), make_behavior("passer")
    for passer in (told, untold):
        passer.reset(1)
        assert passer.act(info) in (0, 1, 2)  # it drives at the ball
    told.executed(3)  # another controller applied stop: the robot did not move
    _, _, _, _, info = env.step(3)
    # Told of the stop, the passer drives on; untold, it believes it is stuck and backs off.
    assert told.act(info) in (0, 1, 2)
    assert untold.act(info) in (4, 5, 6)
