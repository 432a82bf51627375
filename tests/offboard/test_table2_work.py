import dataclasses

import pytest

from cvarl.offboard.experiments.table2 import run_streams
from cvarl.offboard.experiments.table2_setup import build_representation, identify_task
from cvarl.offboard.experiments.table2_work import Job, run_job

_STREAMS = run_streams("validation", 0, {"identifications": 1, "seeds": 1})[0]

_TILES = {"tile_width": 2.0, "n_tilings": 4, "alpha": 0.3, "trace_lambda": 0.8}
_FOREST = {
    **_TILES,
    "state_map": "forest",
    "forest_trees": 3,
    "forest_min_leaf": 2,
    "forest_episodes": 3,
}


@pytest.fixture(scope="module")
def shoot_models():
    return identify_task("shoot", n_samples=1500, seed=0)


def _job(models, demo_rate, learner=_TILES):
    return Job(
        task="shoot",
        row="oracle",
        rep="oracle",
        run=0,
        seed=_STREAMS.learner,
        streams=_STREAMS,
        models=models,
        episodes=6,
        train_time_s=120.0,
        eval_episodes=2,
        eps_episodes=1,
        checkpoints=1,
        validation_episodes=1,
        max_steps=150,
        rep_settings=learner,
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


def test_the_forests_teacher_episodes_count_towards_the_training_budget(shoot_models):
    result = run_job(_job(shoot_models, 0.0, _FOREST))
    assert result["forest_episodes"] == 3
    assert result["train_episodes"] == 6  # 3 to fit the forest, 3 learning
    assert result["curve"][-1]["episodes"] == 6
    tiles = run_job(_job(shoot_models, 0.0))
    assert tiles["forest_episodes"] == 0


def test_an_unknown_state_map_or_a_forest_without_teacher_episodes_is_refused(shoot_models):
    with pytest.raises(ValueError, match="state_map 'grid': expected one of"):
        build_representation(
            "cva", shoot_models, width_px=640, seed=0, learner={**_TILES, "state_map": "grid"}
        )
    with pytest.raises(ValueError, match="a record callback is needed"):
        build_representation("cva", shoot_models, width_px=640, seed=0, learner=_FOREST)


def test_a_job_run_again_gives_the_same_figures(shoot_models):
    job = _job(shoot_models, 0.5, _FOREST)
    first, again = run_job(job), run_job(job)
    for key in ("train_episodes", "lessons", "train_steps", "greedy", "eps", "chosen_episodes"):
        assert first[key] == again[key], key
    assert [c["validation_success"] for c in first["curve"]] == [
        c["validation_success"] for c in again["curve"]
    ]


def test_averaging_changes_what_is_evaluated_not_what_is_learned(shoot_models):
    job = dataclasses.replace(_job(shoot_models, 0.0), episodes=12, checkpoints=3)
    plain = run_job(job)
    averaged = run_job(dataclasses.replace(job, average_rate=1e-9))
    # Two checkpoints fall inside training; evaluating them draws nothing from training's
    # random streams, so the learner takes the same steps whatever it evaluates.
    assert [c["episodes"] for c in averaged["curve"]] == [4, 8, 12]
    assert averaged["train_steps"] == plain["train_steps"]
    same = run_job(dataclasses.replace(job, average_rate=1.0))  # the average is the weights
    assert same["greedy"] == plain["greedy"]
    assert [c["validation_success"] for c in same["curve"]] == [
        c["validation_success"] for c in plain["curve"]
    ]


def test_the_checkpoint_kept_is_the_one_with_the_best_validation_score(shoot_models):
    job = dataclasses.replace(
        _job(shoot_models, 0.3, {**_TILES, "imitation_margin": 1.0}),
        row="cva",
        rep="cva",
        episodes=40,
        checkpoints=4,
        validation_episodes=8,
        hold_cap_steps=3,
        guide_rate=0.5,
        keep_best=True,
    )
    result = run_job(job)
    scores = [c["validation_success"] for c in result["curve"]]
    assert len(scores) == 4 and len(set(scores)) > 1
    best = max(scores)
    # The latest of the best checkpoints (a later one wins a tie), scored on checkpoint
    # starts, which are validation starts.
    kept = [c["episodes"] for c in result["curve"] if c["validation_success"] == best][-1]
    assert result["chosen_episodes"] == kept
    # The teacher's decisions are counted in the budget: every decision of a lesson and
    # about half of the others were its.
    assert result["lessons"] > 0
    assert 0.5 < result["teacher_decisions"] / result["train_decisions"] < 1.0
