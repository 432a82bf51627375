import argparse
import json

import pytest

from cvarl.offboard.experiments import table2
from cvarl.offboard.experiments.table2_report import wilson_interval
from cvarl.shared.bundle import decode_bundle, layout_state_count

ROWS = ("cva_paper", "cva", "current", "window", "oracle", "floor", "random", "ceiling")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("table2")
    parser = argparse.ArgumentParser()
    table2.add_arguments(parser)
    assert table2.run(parser.parse_args(["--quick", "--out", str(out), "--seed", "0"])) == 0
    return out, json.loads((out / "results.json").read_text())


def test_quick_run_writes_every_row_and_the_run_folder(quick_run):
    out, results = quick_run
    for task in ("shoot", "pass"):
        for row in ROWS:
            entry = results[task][row]
            assert 0.0 <= entry["ci95"][0] <= entry["success"] <= entry["ci95"][1] <= 1.0
            assert entry["episodes"] == 100
        assert results[task]["paper_cva"]["success"] in (0.785, 0.532)
    assert (out / "learning_curves.png").stat().st_size > 10_000
    assert json.loads((out / "config.json").read_text())["config"]["seed"] == 0
    assert "cva_paper" in (out / "table2.txt").read_text()
    # The faithful learner's model deploys: its bundle decodes with the right layout.
    bundle = decode_bundle((out / "bundles" / "shoot-cva_paper-seed0.bundle").read_bytes())
    assert bundle.task == "shoot" and not bundle.signature  # unsigned: the trainer signs
    assert bundle.q_table.shape == (layout_state_count(bundle.objects), 7)
    assert [est.object for est in bundle.objects] == ["ball", "goal"]


def test_quick_cva_shooting_beats_the_do_nothing_floor(quick_run):
    _, results = quick_run
    shoot = results["shoot"]
    assert shoot["floor"]["success"] <= 0.02
    assert shoot["cva"]["success"] >= shoot["floor"]["success"] + 0.05
    assert shoot["ceiling"]["success"] >= 0.9


def test_wilson_interval_matches_hand_computed_values():
    # 8 of 10: centre (0.8 + 1.92/10) / 1.384, half 1.96 sqrt(0.016 + 0.0096) / 1.384.
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3)
    assert hi == pytest.approx(0.9433, abs=1e-3)
    assert wilson_interval(0, 50)[0] == 0.0


def test_tile_options_reach_the_learner_and_default_to_the_table_settings():
    parser = argparse.ArgumentParser()
    table2.add_arguments(parser)
    default = table2._settings(parser.parse_args([]))["learner"]
    changed = table2._settings(parser.parse_args(["--tile-width", "0.7", "--tilings", "12"]))
    assert (default["tile_width"], default["n_tilings"]) == (2.0, 12)
    assert (changed["learner"]["tile_width"], changed["learner"]["n_tilings"]) == (0.7, 12)
    several = table2._settings(parser.parse_args(["--tile-width", "2", "0.7"]))["learner"]
    assert several["tile_width"] == [2.0, 0.7]
    assert {
        k: v for k, v in changed["learner"].items() if k not in ("tile_width", "n_tilings")
    } == {k: v for k, v in default.items() if k not in ("tile_width", "n_tilings")}


def test_per_task_settings_reach_each_task_and_an_option_overrides_every_task():
    parser = argparse.ArgumentParser()
    table2.add_arguments(parser)
    default = table2._settings(parser.parse_args([]))
    shoot, passing = default["per_task"]["shoot"], default["per_task"]["pass"]
    assert shoot["hold_cap_steps"] < passing["hold_cap_steps"]
    assert shoot["demo_rate"] > 0 and passing["demo_rate"] == 0
    changed = table2._settings(parser.parse_args(["--hold-cap-steps", "7", "--demo-rate", "0"]))
    assert {t: s["hold_cap_steps"] for t, s in changed["per_task"].items()} == {
        "shoot": 7,
        "pass": 7,
    }
    jobs = table2._jobs("shoot", None, {**default, "rows": ["cva_paper", "cva"], "seeds": 1})
    by_rep = {job.rep: job for job in jobs}
    assert by_rep["cva"].demo_rate == shoot["demo_rate"]
    assert by_rep["cva"].learner["action_gap"] == shoot["action_gap"]
    assert by_rep["cva_paper"].demo_rate == by_rep["cva_paper"].guide_rate == 0.0
    assert by_rep["cva_paper"].hold_cap_steps == shoot["hold_cap_steps"]
