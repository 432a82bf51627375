"""A reward-only Table 2 row trained in the batched world, scored in pymunk."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cvarl.offboard.experiments.table2 import run_streams
from cvarl.offboard.experiments.table2_rows import ROWS, job_fields, load_tuned, row_settings
from cvarl.offboard.experiments.table2_setup import identify_task
from cvarl.offboard.experiments.table2_work import Job, run_job
from cvarl.sim.batch import BatchWorld
from cvarl.sim.batch_env import BatchSoccerEnv

_STREAMS = run_streams("validation", 0, {"identifications": 1, "seeds": 1})[0]


@pytest.fixture(scope="module")
def shoot_models():
    return identify_task("shoot", n_samples=3000, seed=0)


def _job(models, row: str, episodes: int, **change) -> Job:
    fields = job_fields(row_settings(ROWS[row], "shoot", load_tuned()), 10)
    return Job(
        task="shoot",
        row=row,
        rep=ROWS[row].rep,
        run=0,
        seed=_STREAMS.learner,
        streams=_STREAMS,
        models=models,
        episodes=episodes,
        train_time_s=600.0,
        eval_episodes=60,
        eps_episodes=2,
        checkpoints=3,
        validation_episodes=60,
        max_steps=300,
        keep_best=True,
        world="batched",
        batch_envs=32,
        **{**fields, **change},
    )


def _no_truth(*args, **kwargs):
    raise AssertionError("a reward-only learner read the world's truth")


@pytest.mark.parametrize("row", ["cva/alone", "cva/fitted"])
def test_a_reward_only_row_learns_to_shoot_in_the_batched_world_without_the_truth(
    row, shoot_models, monkeypatch
):
    # Every way to the truth of the batched world raises: training and the checkpoints
    # get observations and rewards only.
    monkeypatch.setattr(BatchWorld, "truth", _no_truth)
    monkeypatch.setattr(BatchWorld, "truths", _no_truth)
    monkeypatch.setattr(BatchSoccerEnv, "truth", _no_truth)
    monkeypatch.setattr(BatchSoccerEnv, "truths", _no_truth)
    result = run_job(_job(shoot_models, row, 1500))
    assert result["train_episodes"] >= 1500
    assert result["teacher_decisions"] == result["teacher_episodes"] == 0
    assert [c["episodes"] for c in result["curve"]] == sorted(
        c["episodes"] for c in result["curve"]
    )
    assert len(result["curve"]) == 3
    assert result["chosen_episodes"] in [c["episodes"] for c in result["curve"]]
    # Scored in pymunk on 60 validation starts: random held actions shoot 2.4% (Table 2's
    # test starts), doing nothing 0%; when written, the online learner shot 17% here (10 of
    # 60) and the fitted one 18% (11 of 60).
    assert np.mean(result["greedy"]) > 0.05


@pytest.mark.parametrize("row", ["cva_paper", "cva_paper/fitted"])
def test_the_paper_row_trains_its_tabular_q_in_the_batched_world(row, shoot_models):
    result = run_job(_job(shoot_models, row, 300))
    assert result["train_episodes"] >= 300 and "bundle" in result


def test_fitted_q_iteration_is_refused_in_the_pymunk_world(shoot_models):
    job = dataclasses.replace(_job(shoot_models, "cva/fitted", 10), world="pymunk")
    with pytest.raises(ValueError, match="trains in the batched world only"):
        run_job(job)


def test_a_row_that_takes_from_the_teacher_is_refused_in_the_batched_world(shoot_models):
    job = dataclasses.replace(_job(shoot_models, "cva/alone", 10), guide_rate=0.3)
    with pytest.raises(ValueError, match="trains reward-only rows"):
        run_job(job)
