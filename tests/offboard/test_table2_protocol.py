"""Table 2's protocol: disjoint seeds, identical test starts, no true state, fair rows."""

import dataclasses
import itertools

import numpy as np
import pytest

from cvarl.offboard.experiments import table2
from cvarl.offboard.experiments.protocol import (
    CHECKPOINT_STARTS,
    MAX_SEEDS,
    TEST,
    VALIDATION,
    RunStreams,
)
from cvarl.offboard.experiments.table2_rows import ROWS, job_fields, load_tuned, start_settings
from cvarl.offboard.experiments.table2_setup import build_representation, identify_task
from cvarl.offboard.experiments.table2_tune import TUNED_ROWS, candidates
from cvarl.offboard.experiments.table2_work import Job, _make_env
from cvarl.offboard.learning.encoders import Encoder
from cvarl.offboard.learning.episodes import HoldConfig, run_episode
from cvarl.offboard.learning.qlearning import SparseQ

_ALL = list(ROWS)


def _start_tuned():
    return {t: {r: start_settings(ROWS[r].recipe, t) for r in TUNED_ROWS} for t in table2.TASKS}


@pytest.fixture(scope="module")
def shoot_models():
    return identify_task("shoot", n_samples=1500, seed=0)


def test_validation_and_test_ranges_are_disjoint_and_named_once():
    named = [(f"{s.name}.{k}", r) for s in (VALIDATION, TEST) for k, r in s.ranges().items()]
    named.append(("checkpoint", CHECKPOINT_STARTS))
    for (a, ra), (b, rb) in itertools.combinations(named, 2):
        assert ra.stop <= rb.start or rb.stop <= ra.start, (a, b)
    # The checkpoint starts a run keeps its best on are validation ones: not test starts.
    assert not set(CHECKPOINT_STARTS) & set(TEST.evaluation[: len(CHECKPOINT_STARTS)])


def test_every_run_of_a_split_stays_inside_its_ranges_and_an_offset_past_them_is_refused():
    for split in (VALIDATION, TEST):
        last = RunStreams.of(split, identification=9, seed=MAX_SEEDS - 1, tasks=table2.TASKS)
        for name, block in (("training", last.training), ("evaluation", last.evaluation)):
            assert block.start >= split.ranges()[name].start
            assert block.stop <= split.ranges()[name].stop
        assert set(last.identification.values()) <= set(split.identification)
    with pytest.raises(ValueError, match="test teacher seed #10000000: outside its 10000000 seeds"):
        RunStreams.of(TEST, identification=10, seed=0, tasks=table2.TASKS)
    with pytest.raises(ValueError, match="training seed #10: expected 0 to 9"):
        RunStreams.of(TEST, identification=0, seed=10, tasks=table2.TASKS)


def test_every_row_of_a_run_is_evaluated_on_identical_test_starts():
    budget = table2.BUDGETS["full"]
    streams = table2.run_streams("test", 0, budget)
    assert len(streams) == budget["identifications"] * budget["seeds"] == 10
    models = [object()] * budget["identifications"]
    jobs = table2.jobs_of("shoot", _ALL, models, streams, budget, _start_tuned())
    by_run = {}
    for job in jobs:
        by_run.setdefault(job.run, set()).add(job.streams.evaluation[: job.eval_episodes])
        assert job.streams.evaluation.start in TEST.evaluation
        assert job.streams.training.start in TEST.training
    assert all(len(starts) == 1 for starts in by_run.values())
    # Runs never share a start, and the references score exactly the runs' starts.
    firsts = [next(iter(s)) for s in by_run.values()]
    union = [s for r in firsts for s in r]
    assert len(set(union)) == len(union) == 10 * budget["eval_episodes"]
    references = table2.references_of("shoot", streams, budget)
    assert {ref.name for ref in references} == {"do_nothing", "random_held", "shooter"}
    assert all(sorted(ref.seeds) == sorted(union) for ref in references)
    # A validation run draws none of them.
    val = table2.run_streams("validation", 0, budget)
    assert not set(union) & {s for v in val for s in v.evaluation[: budget["eval_episodes"]]}


def test_the_cva_and_current_jobs_differ_only_in_representation_and_chosen_settings():
    budget = table2.BUDGETS["full"]
    streams = table2.run_streams("test", 0, budget)[:1]
    tuned = _start_tuned()
    cva, current = table2.jobs_of("pass", ["cva", "current"], [None], streams, budget, tuned)
    differ = {
        f.name for f in dataclasses.fields(Job) if getattr(cva, f.name) != getattr(current, f.name)
    }
    assert differ == {"row", "rep"}
    # What the tuning chose differently is the only other difference.
    tuned["pass"]["current"] = {**tuned["pass"]["current"], "hold_cap_steps": 3, "l_max": 4}
    cva, current = table2.jobs_of("pass", ["cva", "current"], [None], streams, budget, tuned)
    differ = {
        f.name for f in dataclasses.fields(Job) if getattr(cva, f.name) != getattr(current, f.name)
    }
    assert differ == {"row", "rep", "hold_cap_steps", "rep_settings"}
    rep_diff = {k for k in cva.rep_settings if cva.rep_settings[k] != current.rep_settings[k]}
    assert rep_diff == {"l_max"}  # chosen, though the current observation has no lags


def test_every_shipped_choice_reaches_its_rows_job_unchanged():
    tuned = load_tuned()
    streams = table2.run_streams("test", 0, {"identifications": 1, "seeds": 1})
    budget = table2.BUDGETS["full"] | {"identifications": 1, "seeds": 1}
    knobs = {f.name for f in dataclasses.fields(Job)}
    for task, rows in tuned.items():
        for row, chosen in rows.items():
            (job,) = table2.jobs_of(task, [row], [None], streams, budget, tuned)
            for key, value in chosen.items():
                if key in knobs:
                    assert getattr(job, key) == value, (task, row, key)
                elif key == "lost_memory":
                    assert job.rep_settings["forest_lost_memory"] == bool(value)
                else:
                    assert job.rep_settings[key] == value, (task, row, key)


def test_a_job_takes_the_budgets_schedule_of_the_world_it_trains_in():
    budget = table2.BUDGETS["quick"]
    streams = table2.run_streams("test", 0, budget)
    alone, guided = table2.jobs_of(
        "shoot", ["cva/alone", "cva"], [None], streams, budget, load_tuned()
    )
    assert (alone.world, alone.episodes, alone.checkpoints, alone.validation_episodes) == (
        "batched",
        budget["batched_episodes"],
        budget["batched_checkpoints"],
        budget["batched_checkpoint_starts"],
    )
    assert (guided.world, guided.episodes, guided.checkpoints, guided.validation_episodes) == (
        "pymunk",
        budget["train_episodes"],
        budget["curve_points"],
        budget["curve_episodes"],
    )


def test_every_tuned_row_gets_the_same_search_and_the_lag_cap_only_where_it_applies():
    cva, current = candidates("cva", "shoot"), candidates("current", "shoot")
    assert cva[0] == current[0] == {}  # the start
    assert [c for c in cva if "l_max" not in c] == current
    assert len(cva) == 7 and len(candidates("cva/alone", "pass")) == 8


def test_an_ablation_that_changes_nothing_is_not_run():
    tuned = _start_tuned()
    assert table2.identical_rows("pass", _ALL, tuned) == {"cva/no-lost-memory": "cva"}
    assert table2.identical_rows("shoot", _ALL, tuned) == {}
    jobs = table2.jobs_of(
        "pass",
        _ALL,
        [None],
        table2.run_streams("test", 0, {"identifications": 1, "seeds": 1}),
        table2.BUDGETS["quick"] | {"identifications": 1, "seeds": 1},
        tuned,
    )
    assert "cva/no-lost-memory" not in {job.row for job in jobs}


class _Poisoned:
    """An encoder whose every ``info`` is replaced by nonsense of the same keys."""

    def __init__(self, encoder: Encoder, rng: np.random.Generator) -> None:
        self._encoder = encoder
        self._rng = rng

    def __getattr__(self, name):
        return getattr(self._encoder, name)

    def observe(self, ys, info):
        poison = {
            key: self._rng.normal(size=np.shape(value)) * 1e3
            for key, value in info.items()
            if isinstance(value, (tuple, list, np.ndarray))
        }
        return self._encoder.observe(ys, {**info, **poison})


def _actions(rep, models, poisoned, seed=6_000_123):
    env = _make_env("shoot", 120, models.objects)
    settings = {**start_settings("guided", "shoot"), "state_map": "tiles", "n_tilings": 4}
    learner = job_fields(settings, forest_episodes=0)["rep_settings"]
    encoder, features, config = build_representation(
        rep, models, width_px=env.config.camera.width_px, seed=0, learner=learner
    )
    if poisoned:
        encoder = _Poisoned(encoder, np.random.default_rng(1))
    agent = SparseQ(config, np.random.default_rng(0))
    agent.W = np.random.default_rng(2).normal(size=agent.W.shape)
    chosen = []
    choose = agent.choose
    agent.choose = lambda x, eps=None: chosen.append(choose(x, eps)[0]) or (chosen[-1], True)
    outcome = run_episode(
        env, "shoot", encoder, features, agent, seed=seed, hold=HoldConfig(cap_steps=3)
    )
    return chosen, outcome.steps


@pytest.mark.parametrize("rep", ["cva", "current", "cva_paper"])
def test_poisoned_info_changes_no_action_of_a_row_that_sees_only_its_camera(shoot_models, rep):
    clean, steps = _actions(rep, shoot_models, poisoned=False)
    dirty, dirty_steps = _actions(rep, shoot_models, poisoned=True)
    assert len(set(clean)) > 1 and steps > 10
    assert (dirty, dirty_steps) == (clean, steps)


def test_poisoned_info_does_change_the_true_state_row(shoot_models):
    # The check above can fail: the oracle row reads info, and poisoning it shows.
    assert _actions("oracle", shoot_models, poisoned=True) != _actions(
        "oracle", shoot_models, poisoned=False
    )
