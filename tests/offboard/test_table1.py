"""Tests of ``cvarl experiment table1`` (the paper's Table 1) and its parts."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from cvarl.offboard.experiments import table1
from cvarl.offboard.experiments.table1_report import PAPER, check_targets
from cvarl.offboard.experiments.table1_work import (
    BLOB_NOISE_PX,
    ROWS,
    identify_fitting,
    predict_within_episodes,
    prediction_errors,
)
from cvarl.offboard.identification.criteria import parameter_count
from cvarl.offboard.systems import held_random_inputs, random_system, simulate
from cvarl.onboard.blobs import BlobExtractor, BlobsConfig
from cvarl.shared.features import FEATURE_NAMES
from cvarl.sim.collect import collect
from cvarl.sim.world import World


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    table1.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.mark.timeout(240)
def test_quick_run_writes_every_object_the_plots_and_prints_the_paper(tmp_path, capsys):
    out = tmp_path / "t1"
    assert table1.run(_parse(["--quick", "--out", str(out), "--processes", "2"])) == 0
    printed = capsys.readouterr().out
    for row in ROWS:
        assert row in printed
    assert "-800" in printed and "0.232" in printed and "targets:" in printed

    results = json.loads((out / "results.json").read_text())
    assert list(results) == list(ROWS)
    for row, entry in results.items():
        assert {"l", "n", "logdet_R", "aic", "N", "paper", "per_seed"} <= set(entry)
        assert entry["N"] == 1000 and len(entry["per_seed"]) == 2
        assert entry["paper"]["n"] == PAPER[row]["n"]
        for record in entry["per_seed"]:
            q = PAPER[row]["q"]
            assert record["n"] >= 1 and record["n"] <= min(record["l"] * (2 + q), record["l"] * q)
            assert record["l"] >= 1 and record["l"] <= record["l_max"] <= 8
        assert set(entry["options"]) == {"default", "paper_lag_rule", "plain", "out_of_fold"}
        assert set(entry["sweep"]) == {"1000", "3000"}
    # The ball is predicted far better than by its mean (the model does its job).
    assert results["ball"]["nmse"] < 0.1
    checks = json.loads((out / "checks.json").read_text())
    assert "n_goal<=line<=ball<robots" in checks
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["seed"] == 0 and config["config"]["seeds"] == 2
    assert config["config"]["noise_px"] == BLOB_NOISE_PX
    assert "Gaussian noise px: ball 0.8" in printed
    for png in ("ball_prediction.png", "orders.png", "sweep.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_paper_rows_imply_their_sample_count_by_eq_6_and_7():
    line = PAPER["line"]
    expected = (-800 - 2 * parameter_count(3, 2, 4)) / -2.14
    assert line["implied_N"] == pytest.approx(expected)
    assert 400 < line["implied_N"] < 440
    assert PAPER["goal"]["implied_N"] is None  # log|R| = -0.001 implies nothing


def test_tasks_share_a_collection_seed_across_sample_counts_and_differ_across_repeats():
    tasks = table1.build_tasks(seed=3, seeds=2, samples=500, sweep=(200, 500), l_max=4, noise_px=())
    assert len(tasks) == 2 * 2 * 2  # repeats x other robots x sample counts (500 once)
    seeds = {(t.seed_index, t.other): set() for t in tasks}
    for t in tasks:
        seeds[(t.seed_index, t.other)].add(t.seed)
    assert all(len(s) == 1 for s in seeds.values())
    assert len({next(iter(s)) for s in seeds.values()}) == 4
    assert tasks[0].n_steps == 500 and sum(t.figure for t in tasks) == 1
    other = table1.build_tasks(seed=4, seeds=2, samples=500, sweep=(), l_max=4, noise_px=())
    assert {t.seed for t in other}.isdisjoint({t.seed for t in tasks})


def test_identify_fitting_lowers_the_lag_limit_on_short_data():
    rng = np.random.default_rng(0)
    u = held_random_inputs(120, 2, rng)
    y = simulate(random_system(2, 2, 2, rng), u, rng, noise_ratio=0.01)
    episode = np.zeros(120, dtype=np.int64)
    result, limit = identify_fitting(u, y, episode, l_max=8, lag_rule="aic", variant="larimore")
    assert result is not None and 1 <= limit < 8 and result.model.l <= limit
    assert identify_fitting(
        u[:5], y[:5], episode[:5], l_max=3, lag_rule="aic", variant="larimore"
    ) == (None, 0)


def test_prediction_errors_are_small_for_a_known_system_and_skip_episode_starts():
    rng = np.random.default_rng(1)
    u = held_random_inputs(3000, 2, rng)
    y = simulate(random_system(2, 2, 2, rng), u, rng, noise_ratio=0.01)
    episode = np.repeat([0, 1], 1500)
    result, _ = identify_fitting(u, y, episode, l_max=3, lag_rule="aic", variant="larimore")
    errors = prediction_errors(result.model, u, y, episode)
    assert errors["nmse"] < 0.01
    # CVAModel.predict predicts the second episode's first row from the first one's end;
    # across a reset that is no prediction, so it is left out.
    raw = result.model.predict(u, y, episode)
    ours = predict_within_episodes(result.model, u, y, episode)
    assert np.isfinite(raw[1500]).all() and np.isnan(ours[1500]).all()
    keep = np.ones(3000, dtype=bool)
    keep[[0, 1500]] = False
    np.testing.assert_array_equal(ours[keep], raw[keep])


def _entry(per_seed_ln: list[tuple[int, int]], nmse: float, row: str) -> dict:
    per_seed = [{"l": l, "n": n} for l, n in per_seed_ln]
    paper = PAPER[row]
    within = sum(abs(l - paper["l"]) <= 1 and abs(n - paper["n"]) <= 1 for l, n in per_seed_ln)
    return {"per_seed": per_seed, "nmse": nmse, "within_1": within, "seeds": len(per_seed)}


def test_targets_hold_on_the_papers_own_numbers_and_fail_on_swapped_ones():
    paper_like = {
        row: _entry([(PAPER[row]["l"], PAPER[row]["n"])] * 2, nmse, row)
        for row, nmse in zip(ROWS, (0.01, 0.02, 0.05, 0.4, 0.1), strict=True)
    }
    checks = check_targets(paper_like)
    assert all(c["held"] for c in checks.values()), checks
    swapped = dict(paper_like)
    swapped["goal"] = _entry([(2, 5), (1, 2)], 0.5, "goal")
    checks = check_targets(swapped)
    assert not checks["l_1_for_goal_and_line"]["held"]
    assert not checks["n_goal<=line<=ball<robots"]["held"]
    assert checks["n_goal<=line<=ball<robots"]["detail"] == "1/2 seeds"
    assert checks["random_walk_predicted_worst"]["detail"]["worst_by_nmse"] == "goal"


def test_sweep_option_rejects_a_bad_list():
    with pytest.raises(SystemExit):
        _parse(["--sweep", "2000,abc"])
    assert _parse(["--sweep", "2e3,1e4"]).sweep == (2000, 10000)


def test_noise_option_names_the_measured_blob_error_none_or_one_level():
    assert dict(_parse([]).noise) == BLOB_NOISE_PX
    assert _parse(["--noise", "none"]).noise == ()
    assert dict(_parse(["--noise", "1.5"]).noise) == {k: 1.5 for k in FEATURE_NAMES}
    for bad in ("loud", "-1"):
        with pytest.raises(SystemExit):
            _parse(["--noise", bad])


def _blob_errors(frames_per_collection: int) -> dict[str, np.ndarray]:
    """The blob extractor's errors on rendered views of collections, within 10 px."""
    errors = {kind: [] for kind in FEATURE_NAMES}
    extractor = BlobExtractor(BlobsConfig(), width_px=640, height_px=480)
    for seed, other in ((21, "random_walk"), (22, "move_to_ball")):
        data = collect(2000, seed=seed, other=other)
        world = World(n_robots=2)
        rows = np.random.default_rng(seed).choice(2000, frames_per_collection, replace=False)
        for t in rows:
            world.reset(
                robots=[tuple(data.truth["pose"][t]), tuple(data.truth["other"][t])],
                ball=tuple(data.truth["ball"][t]),
            )
            truth, got = world.observe(0), extractor.extract(world.render(0))
            for kind in FEATURE_NAMES:
                e = got[kind] - truth[kind]
                if np.isfinite(e).all() and np.abs(e).max() <= 10.0:
                    errors[kind].append(e)
    return {kind: np.asarray(e) for kind, e in errors.items()}


@pytest.mark.timeout(120)
def test_blob_noise_constants_are_the_extractors_measured_error_on_sim_frames():
    errors = _blob_errors(frames_per_collection=600)
    for kind, e in errors.items():
        # The constant is the errors' standard deviation, rounded. The line has few views
        # within 10 px of the truth (the goal mouth cuts its white blob in two), so it
        # has the least support and the most slack.
        assert len(e) >= (5 if kind == "line" else 300), (kind, len(e))
        slack = 1.5 if kind == "line" else 0.4
        assert abs(e.std() - BLOB_NOISE_PX[kind]) <= slack, (kind, e.std())
