"""``cvarl experiment action-rules``: identify, score each rule, and write the table."""

import json

from cvarl.shared.cli import main


def test_the_quick_run_scores_each_rule_against_the_free_controllers(tmp_path, capsys):
    out = tmp_path / "rules"
    assert main(["experiment", "action-rules", "--quick", "--out", str(out)]) == 0
    figures = json.loads((out / "results.json").read_text())["rules"]
    names = [f["rule"] for f in figures]
    assert names == ["every frame", "fixed 5", "3-bin key, cap 15 (today)"]
    every, fixed, _ = figures
    assert every["kept"]  # the reference keeps all of itself
    assert every["decisions_per_frame"] == 1.0
    assert 0.19 <= fixed["decisions_per_frame"] <= 0.25  # about one frame in five
    for figure in figures:
        assert figure["shooter_goals"]["trials"] == 20
    assert (out / "action_rules.png").stat().st_size > 0
    assert "3-bin key, cap 15 (today)" in capsys.readouterr().out
