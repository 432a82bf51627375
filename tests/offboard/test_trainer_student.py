"""The trainer's student learner: DAgger in the fleet game, deployed as an ``mlp`` bundle."""

import pytest
from trainer_helpers import collected_job

from cvarl.offboard.trainer.learning import TrainSettings, job_env, run_refit, sim_training
from cvarl.shared.bundle import decode_bundle
from cvarl.shared.errors import ConfigError
from cvarl.sim.collect import collect
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_eval import make_player, play_trials

pytestmark = pytest.mark.timeout(300)

#: The trainer's first training seed: DAgger's round 0 plays from it.
TRAIN_SEED_BASE = 70_000_000
TRIAL_STEPS = 200


@pytest.fixture(scope="module")
def shoot_data():
    return collect(3000, seed=3, other=None)


def _job(data, task="shoot", **settings):
    settings = TrainSettings(
        learner="student", world="pymunk", trial_steps=TRIAL_STEPS, eval_episodes=2, **settings
    )
    return collected_job(data, settings, robot="r2", task=task, version=3)


def test_a_shooters_student_deploys_a_belief_network_after_rounds_whose_first_is_the_teacher(
    shoot_data,
):
    result = run_refit(_job(shoot_data, dagger_rounds=2, dagger_trials=3))
    bundle = decode_bundle(result.bundle)
    assert bundle.policy == "mlp" and bundle.mlp.belief is not None
    assert bundle.robot == "r2" and bundle.version == 3 and not bundle.signature
    assert bundle.hold_cap_steps == 1  # the every-frame rule it was copied under
    training = result.training
    assert (training["learner"], training["teacher"], training["view"]) == (
        "student",
        "sighted",
        "belief",
    )
    assert [row["episodes"] for row in training["curve"]] == [3, 6]
    # Round 0: the sighted teacher drives, free (the every-frame rule), with the hand-coded
    # passer, on the trainer's first training starts: its goals are the teacher's own.
    config = SimConfig()
    teacher = make_player("sighted", "shooter", config, trial_steps=TRIAL_STEPS)
    passer = make_player("hand-coded", "passer", config)
    seeds = range(TRAIN_SEED_BASE, TRAIN_SEED_BASE + 3)
    goals = [r.goal for r in play_trials(passer, teacher, seeds, trial_steps=TRIAL_STEPS)]
    first = training["curve"][0]
    assert first["train_success"] == pytest.approx(sum(goals) / 3)
    assert first["agreement"] == 1.0  # the teacher's own decisions
    assert training["curve"][1]["frames"] > first["frames"]  # round 1's frames aggregated
    assert 0.0 <= result.evaluation["success"] <= 1.0


@pytest.mark.parametrize("knob", ["student_teacher", "student_view"])
def test_the_shooters_teacher_and_view_are_refused_for_the_passers_task(knob):
    other = {"student_teacher": "hand-coded", "student_view": "camera"}
    other.pop(knob)
    with pytest.raises(ConfigError, match=rf"by_task\.pass: training\.{knob} = .* is the shoot"):
        TrainSettings(by_task={"pass": {"learner": "student", "world": "pymunk", **other}})


def test_a_passers_refit_with_the_shooters_student_is_refused_before_it_trains(shoot_data):
    job = _job(shoot_data, task="pass")
    with pytest.raises(ConfigError, match="student_teacher = 'sighted' is the shooter's"):
        run_refit(job)


@pytest.mark.parametrize(
    ("settings", "names"),
    [
        ({"mode": "offline"}, "training.mode = 'sim'"),
        ({"scenario": "table2"}, "training.scenario = 'fleet'"),
        ({"student_view": "pixels"}, "training.student_view: expected one of"),
        ({"dagger_rounds": 0}, "training.dagger_rounds: expected an int >= 1"),
    ],
)
def test_a_student_outside_the_fleet_game_or_out_of_range_is_refused(settings, names):
    with pytest.raises(ConfigError, match=names):
        TrainSettings(learner="student", world="pymunk", **settings)


def test_a_student_in_the_batched_world_is_told_to_play_in_pymunk():
    with pytest.raises(ConfigError, match=r"set training\.world = 'pymunk'"):
        TrainSettings(learner="student")


def test_a_student_has_no_q_learner_to_train(shoot_data):
    job = _job(shoot_data)
    with pytest.raises(ValueError, match="learner 'student' has no Q-learner"):
        sim_training(job, [], job_env(job))
