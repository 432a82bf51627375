"""table2-tune on the quick budget: one row searched, every other row's settings kept."""

import argparse
import json

from cvarl.offboard.experiments import table2_tune
from cvarl.offboard.experiments.table2_rows import load_tuned


def test_a_tuning_run_of_one_row_keeps_the_other_rows_settings_from_its_base(tmp_path):
    parser = argparse.ArgumentParser()
    table2_tune.add_arguments(parser)
    out = tmp_path / "tune"
    argv = ["--quick", "--out", str(out), "--tasks", "shoot", "--rows", "current/alone"]
    argv += ["--seeds", "1", "--processes", "1"]
    assert table2_tune.run(parser.parse_args(argv)) == 0
    tuned = json.loads((out / "tuned.json").read_text())
    shipped = load_tuned()
    assert tuned["tuned_here"] == ["shoot:current/alone"]
    # The searched row: its start and each single change were scored, on validation seeds.
    probes = tuned["probes"]["shoot"]["current/alone"]
    assert probes[0]["change"] == {} and len(probes) >= len(
        table2_tune.candidates("current/alone", "shoot")
    )
    assert tuned["split"] == "validation"
    # Every other row, of both tasks, is the shipped file's.
    for task, rows in shipped.items():
        for row, settings in rows.items():
            if (task, row) != ("shoot", "current/alone"):
                assert tuned["chosen"][task][row] == settings
    assert set(tuned["chosen"]["shoot"]["current/alone"]) >= {"n_step", "hold_cap_steps"}
    assert "<- chosen" in (out / "tuning.txt").read_text()
