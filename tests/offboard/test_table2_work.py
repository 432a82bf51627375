import pytest

from cvarl.offboard.experiments.table2_setup import identify_task
from cvarl.offboard.experiments.table2_work import Job, run_job

_TILES = {"tile_width": 2.0, "n_tilings": 4, "alpha": 0.3, "trace_lambda": 0.8}


@pytest.fixture(scope="module")
def shoot_models():
    return identify_task("shoot", n_samples=1500, seed=0)


def _job(models, demo_rate):
    return Job(
        task="shoot",
        rep="oracle",
        seed=0,
        models=models,
        train_episodes=6,
        train_time_s=120.0,
        eval_episodes=2,
        eps_episodes=1,
        curve_points=1,
        curve_episodes=1,
        max_steps=150,
        learner=_TILES,
        hold_cap_steps=5,
        demo_rate=demo_rate,
        demo_sweeps=2,
    )


def test_lessons_are_counted_and_leave_the_curriculum_alone(shoot_models):
    taught = run_job(_job(shoot_models, 1.0))
    assert taught["lessons"] == taught["train_episodes"] == 6
    # Every episode was a lesson from a default start: none counted towards LEM.
    assert taught["difficulty"] == 0.0
    alone = run_job(_job(shoot_models, 0.0))
    assert (alone["lessons"], alone["train_episodes"]) == (0, 6)
