"""One training schedule: checkpoints at their marks, the best kept, and every caller on it."""

import dataclasses

import numpy as np
import pytest
from trainer_helpers import collected_job

import cvarl.offboard.experiments.fleet_learning as fleet_learning
import cvarl.offboard.experiments.table2_work as table2_work
import cvarl.offboard.learning.training as training_module
import cvarl.offboard.trainer.learning as trainer_learning
from cvarl.offboard.experiments.table2 import run_streams
from cvarl.offboard.experiments.table2_setup import identify_task
from cvarl.offboard.learning.batch_training import TrainingProgress
from cvarl.offboard.learning.training import Schedule, train
from cvarl.offboard.trainer.learning import TrainSettings
from cvarl.shared.errors import ConfigError
from cvarl.sim.collect import collect


class _Counting:
    """A training whose weights are its episode count and whose episodes all succeed."""

    def __init__(self, per_run=1):
        self.episodes = 0
        self.per_run = per_run  # at least this many episodes end per run (a batch's)
        self.difficulty = 0.25

    def run(self, episodes):
        ended = max(episodes, self.per_run)
        self.episodes += ended
        return TrainingProgress(episodes=ended, successes=ended, steps=10 * ended, decisions=ended)

    def weights(self):
        return np.array([float(self.episodes)])


def test_checkpoints_fall_at_their_marks_and_the_last_at_the_end():
    trained = train(lambda r: _Counting(), lambda r, w: 0.0, Schedule(episodes=30, checkpoints=4))
    # ceil(30 / 4) = 8 episodes a share: marks at 1/4, 2/4, 3/4, and the end.
    assert [p["episodes"] for p in trained.curve] == [8, 16, 24, 30]
    assert trained.progress == TrainingProgress(30, 30, 300, 30)
    assert trained.curve[-1]["train_success"] == 1.0 and trained.difficulty == 0.25


def test_a_batch_that_ends_more_episodes_than_asked_is_counted_as_it_ran():
    trained = train(
        lambda r: _Counting(per_run=64), lambda r, w: 0.0, Schedule(episodes=100, checkpoints=2)
    )
    assert [p["episodes"] for p in trained.curve] == [64, 128]


def test_the_best_validated_checkpoint_is_kept_the_later_one_on_ties():
    scores = {8: 0.2, 16: 0.5, 24: 0.5, 30: 0.1}
    trained = train(
        lambda r: _Counting(),
        lambda r, w: scores[int(w[0])],
        Schedule(episodes=30, checkpoints=4),
    )
    assert (trained.score, trained.chosen_episodes, float(trained.weights[0])) == (0.5, 24, 24.0)


def test_without_keep_best_the_last_checkpoint_is_kept():
    scores = {8: 0.9, 16: 0.5}
    trained = train(
        lambda r: _Counting(),
        lambda r, w: scores[int(w[0])],
        Schedule(episodes=16, checkpoints=2, keep_best=False),
    )
    assert (trained.score, trained.chosen_episodes) == (0.5, 16)


def test_restarts_train_their_own_learners_and_the_best_of_all_is_kept():
    built = []

    def start(restart):
        built.append(restart)
        return _Counting()

    def validate(restart, weights):
        return {(0, 5): 0.3, (0, 10): 0.4, (1, 5): 0.6, (1, 10): 0.2, (2, 5): 0.6}.get(
            (restart, int(weights[0])), 0.0
        )

    trained = train(start, validate, Schedule(episodes=10, checkpoints=2, restarts=3))
    assert built == [0, 1, 2]
    # Restart 2 ties restart 1's best: the earlier restart keeps it.
    assert (trained.restart, trained.chosen_episodes, trained.score) == (1, 5, 0.6)
    assert trained.progress.episodes == 30
    assert [(p["restart"], p["episodes"]) for p in trained.curve] == [
        (0, 5),
        (0, 10),
        (1, 5),
        (1, 10),
        (2, 5),
        (2, 10),
    ]


def test_a_spent_time_budget_stops_training_at_its_one_checkpoint():
    trained = train(
        lambda r: _Counting(), lambda r, w: 0.0, Schedule(episodes=10, checkpoints=3, time_s=1e-9)
    )
    assert [p["episodes"] for p in trained.curve] == [0]


def test_progress_is_told_over_all_restarts():
    told = []
    train(
        lambda r: _Counting(),
        lambda r, w: 0.0,
        Schedule(episodes=4, checkpoints=2, restarts=2),
        on_progress=lambda done, planned: told.append((done, planned)),
    )
    assert told == [(2, 8), (4, 8), (6, 8), (8, 8)]


@pytest.mark.parametrize(
    "settings", [{"episodes": 0}, {"checkpoints": 0}, {"restarts": 0}, {"time_s": 0.0}]
)
def test_a_schedule_out_of_range_is_refused(settings):
    with pytest.raises(ConfigError, match="Schedule: expected"):
        Schedule(**{"episodes": 10, "checkpoints": 2, **settings})


@pytest.fixture
def spy(monkeypatch):
    """Every caller's ``train``, replaced by one spy that calls the real one."""
    calls = []
    real = training_module.train

    def spying(start, validate, schedule, **kwargs):
        calls.append(schedule)
        return real(start, validate, schedule, **kwargs)

    for module in (trainer_learning, table2_work):
        assert module.train is real  # the caller learns through the one schedule
        monkeypatch.setattr(module, "train", spying)
    return calls


def _refit_job(world):
    settings = TrainSettings(
        episodes=12, eval_episodes=2, checkpoints=2, validation_episodes=2, world=world
    )
    return collected_job(collect(1500, seed=3, other=None), settings)


def test_the_trainer_table2_and_the_fleet_experiment_all_train_through_one_train(spy):
    job = _refit_job("batched")
    trainer_learning.run_refit(dataclasses.replace(job, settings=job.settings))
    assert [s.episodes for s in spy] == [12]
    _, _, bundle, training = fleet_learning._refit(_refit_job("pymunk"))
    assert bundle and training["episodes"] == 12 and len(spy) == 2
    # The experiment keeps each object's chosen order beside the training figures.
    assert {"l", "n", "n_deployed", "at_boundary"} <= set(training["orders"]["ball"])
    streams = run_streams("validation", 0, {"identifications": 1, "seeds": 1})[0]
    table2_work.run_job(
        table2_work.Job(
            task="shoot",
            row="cva",
            rep="cva",
            run=0,
            seed=streams.learner,
            streams=streams,
            models=identify_task("shoot", n_samples=1500, seed=0),
            episodes=4,
            train_time_s=60.0,
            eval_episodes=1,
            eps_episodes=1,
            checkpoints=2,
            validation_episodes=1,
            max_steps=60,
            rep_settings={"tile_width": 2.0, "n_tilings": 4, "alpha": 0.3},
        )
    )
    assert [s.checkpoints for s in spy] == [2, 2, 2]
