"""Degenerate data is refused with its reason, identically on every CPU; edge choices are flagged.

A noiseless trajectory predicts y exactly: log|R| is -inf from the minimal exact order up,
decided against an explicit tolerance (offboard/identification/rank.py), not by whether a
Cholesky factor of a nearly singular matrix happened to break down on the BLAS kernel.
"""

import json
import logging
import math
import os
import platform
import re
import subprocess
import sys

import numpy as np
import pytest

from cvarl.offboard.cva import DegenerateDataError, identify
from cvarl.offboard.systems import held_random_inputs, random_system, simulate
from cvarl.shared.cli import main
from cvarl.shared.errors import IdentificationError

N_ROWS = 3000
EPISODES = np.arange(N_ROWS) // 500  # six episodes


def _system_data(order, q, *, seed=0, noise_ratio=0.0, n_rows=N_ROWS):
    rng = np.random.default_rng(seed)
    system = random_system(order, 2, q, rng)
    u = held_random_inputs(n_rows, 2, rng)
    return u, 100.0 * simulate(system, u, rng, noise_ratio=noise_ratio) + 320.0


def _circle(n_rows=1500):
    """The trainer tests' ball: a noiseless circle in pixels, hidden every 50th frame."""
    t = np.arange(n_rows)
    y = np.c_[320.0 + 100 * np.cos(t / 10), 240.0 + 50 * np.sin(t / 10)]
    y[t % 50 == 0] = np.nan
    return held_random_inputs(n_rows, 2, np.random.default_rng(4)), y


def _refusal(u, y, **kwargs):
    with pytest.raises(DegenerateDataError) as caught:
        identify(u, y, **kwargs)
    return caught.value


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_a_noiseless_system_is_refused_as_an_exact_fit_at_its_true_order(order):
    # One output: the past must hold `order` steps to give the state, so y is predicted
    # exactly first at l = n = order, and every (l, n) before that has a finite log|R|.
    u, y = _system_data(order, 1, seed=order)
    err = _refusal(u, y, l_max=order + 1, episode=EPISODES)
    assert [flag.kind for flag in err.flags] == ["exact_fit"]
    assert isinstance(err, IdentificationError)
    result = err.result
    assert (result.model.l, result.model.n) == (order, order)
    assert math.isinf(result.model.logdet_R) and result.model.logdet_R < 0
    before = [row for row in result.table if (row.l, row.n) < (order, order)]
    assert all(math.isfinite(row.logdet_R) for row in before)
    assert f"y is predicted exactly at l = {order}, n = {order} (log|R| = -inf" in str(err)


def test_noisy_data_of_the_same_systems_is_accepted_without_refusals():
    u, y = _system_data(3, 1, seed=3, noise_ratio=0.05)
    result = identify(u, y, l_max=4, episode=EPISODES)
    assert result.refusals == () and math.isfinite(result.model.logdet_R)


_DECISION = """
import json, sys
import numpy as np
sys.path.insert(0, HERE)
from test_identify_degenerate import _circle
from cvarl.offboard.cva import DegenerateDataError, identify
u, y = _circle()
try:
    identify(u, y, l_max=3, episode=np.arange(len(u)) // 300)
    print(json.dumps(None))
except DegenerateDataError as err:
    r = err.result
    rows = [[row.l, row.n, float(f"{row.logdet_R:.6g}")] for row in r.table]
    print(json.dumps([r.model.l, r.model.n, [f.kind for f in r.flags], rows, r.tied]))
"""


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 BLAS kernels")
def test_a_noiseless_trajectory_gets_the_same_decision_on_every_blas_kernel():
    # The npz export test's failure: on the Haswell kernel the circle failed "the
    # regressors are linearly dependent", on SkylakeX it identified. Both kernels (and
    # the oldest x86-64 one) must now refuse it for the same reason at the same (l, n).
    script = _DECISION.replace("HERE", repr(os.path.dirname(__file__)))
    decisions = {}
    for kernel in ("Prescott", "Haswell"):
        env = {**os.environ, "OPENBLAS_CORETYPE": kernel, "OPENBLAS_NUM_THREADS": "1"}
        done = subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
        )
        decisions[kernel] = json.loads(done.stdout.strip().splitlines()[-1])
    # The whole table, not only the decision: its finite entries to 6 digits.
    assert decisions["Prescott"] == decisions["Haswell"]
    l, n, kinds, rows, tied = decisions["Haswell"]
    # The circle is a rotation: y(t) is an affine function of y(t-1), order 2 at l = 1.
    assert (l, n) == (1, 2) and kinds == ["exact_fit"]
    assert rows[0] == [1, 2, -math.inf]
    # n = 1 would take one of two variates of correlation 1: any rotation of them.
    assert tied[0] == [1, 1]


def test_a_looped_camera_folder_is_refused_naming_the_loop():
    # A folder of 6 frames played in a loop while the robot explores: the same feature
    # rows over and over, whatever the actions; on one of the frames the ball is not seen.
    rng = np.random.default_rng(5)
    u = held_random_inputs(1800, 2, rng)
    frames = 320.0 + 40.0 * rng.standard_normal((6, 4))
    frames[3] = np.nan
    y = frames[np.arange(1800) % 6]
    err = _refusal(u, y, l_max=3, episode=np.arange(1800) // 300)
    assert "repeated_frames" in [flag.kind for flag in err.flags]
    assert re.search(
        r"only 5 distinct feature rows among 1500 visible samples \(each seen 300 times on "
        r"average; the sequence repeats every 6 rows\)",
        str(err),
    )


def test_repeated_frames_are_refused_even_where_the_search_cannot_run():
    # Two frames alternating: the canonical analysis itself fails on them; the refusal
    # still names the loop, and there is no result to show.
    rng = np.random.default_rng(6)
    u = held_random_inputs(1200, 2, rng)
    y = np.array([[300.0, 200.0], [310.0, 205.0]])[np.arange(1200) % 2]
    err = _refusal(u, y, l_max=2, episode=np.arange(1200) // 300)
    assert "repeated_frames" in [flag.kind for flag in err.flags]
    assert "the sequence repeats every 2 rows" in str(err)


def test_one_episode_is_flagged_and_refused_when_asked():
    u, y = _system_data(2, 2, seed=1, noise_ratio=0.1)
    one = np.zeros(N_ROWS, dtype=int)
    result = identify(u, y, l_max=2, episode=one)
    assert (result.flags[0].kind, result.flags[0].refuses) == ("one_episode", False)
    assert "every visible sample is in one episode (id 0, 3000 samples)" in str(result.flags[0])
    assert "warning (one_episode)" in result.format_table()
    err = _refusal(u, y, l_max=2, episode=one, refuse=("exact_fit", "one_episode"))
    assert [flag.kind for flag in err.flags] == ["one_episode"]
    assert err.result.model.n == result.model.n == 2  # the identification itself went through
    # Without episode ids the record is one continuous run by the caller's word.
    assert "one_episode" not in [f.kind for f in identify(u, y, l_max=2).flags]
    assert "one_episode" not in [f.kind for f in identify(u, y, l_max=2, episode=EPISODES).flags]


def test_an_unknown_refusal_kind_is_rejected_naming_the_kinds():
    u, y = _system_data(2, 2, seed=1, noise_ratio=0.1)
    with pytest.raises(IdentificationError, match=r"refuse: expected a sequence of flag kinds"):
        identify(u, y, refuse=("loops",))
    with pytest.raises(IdentificationError, match=r"out of \('exact_fit', "):
        identify(u, y, refuse="exact_fit")


def test_a_feature_that_is_a_combination_of_others_is_refused_by_index():
    u, y = _system_data(2, 2, seed=2, noise_ratio=0.1)
    y = np.c_[y, 2.0 * y[:, 0] - y[:, 1]]
    err = _refusal(u, y, l_max=2, episode=EPISODES)
    assert "dependent_features" in [flag.kind for flag in err.flags]
    assert "features [0, 1, 2] of y are linearly dependent" in str(err)


def test_a_minimum_at_the_largest_order_and_lag_is_flagged_in_result_table_and_log(caplog):
    # Order 4 with q = 2 and l_max = 2: n can reach min(l(m+q), kq) = 4 only at l = 2.
    u, y = _system_data(4, 2, seed=7, noise_ratio=0.05)
    with caplog.at_level(logging.WARNING, logger="cvarl.offboard.identification.search"):
        result = identify(u, y, l_max=2, episode=EPISODES)
    assert (result.model.l, result.model.n) == (2, 4)
    assert [flag.kind for flag in result.flags] == ["order_at_boundary", "lag_at_boundary"]
    assert result.at_boundary and result.refusals == ()
    starred = next(line for line in result.format_table().splitlines() if " *" in line)
    assert starred.endswith("<- largest n searched, largest l searched")
    assert "n = 4 (at l = 2) is the largest order searched (min(l(m+q), kq) = min(8, 4)" in (
        result.format_table()
    )
    logged = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("order_at_boundary" in m for m in logged)
    assert any("lag_at_boundary" in m for m in logged)


def test_a_lag_at_l_max_alone_is_flagged_without_the_order():
    u, y = _system_data(3, 4, seed=8, noise_ratio=0.05)
    result = identify(u, y, l_max=1, episode=EPISODES)
    assert (result.model.l, result.model.n) == (1, 3)  # below min(l(m+q), kq) = 4
    assert [flag.kind for flag in result.flags] == ["lag_at_boundary"]
    assert "l = 1 is the largest lag searched (l_max = 1; try a larger --l-max)" in str(
        result.flags[0]
    )


def test_the_chosen_line_gives_the_starred_rows_log_r_and_says_why_the_refit_differs(capsys):
    argv = ["identify-demo", "--order", "3", "--outputs", "3", "--samples", "3000"]
    assert main([*argv, "--l-max", "3", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    starred = next(
        line for line in out.splitlines() if line.rstrip().endswith("*") or " * " in line
    )
    row_logdet = starred.split()[2]
    chosen = next(line for line in out.splitlines() if line.startswith("chosen:"))
    samples = re.search(r"scored on (\d+) samples", out).group(1)
    assert f"log|R| = {row_logdet} held out on the {samples} common samples (the starred row)" in (
        chosen
    )
    assert re.search(
        r"refitted on all \d+ rows usable at l = \d has log\|R\| = -?[\d.]+ in sample", chosen
    )


def test_the_cli_prints_the_table_of_refused_data_and_exits_1(tmp_path, capsys):
    u, y = _circle()
    path = tmp_path / "circle.npz"
    np.savez(path, u=u, y=y, episode=np.arange(len(u)) // 300)
    assert main(["identify", str(path), "--l-max", "2"]) == 1
    out = capsys.readouterr().out
    assert re.search(r"\n  1   2 +-inf +-inf \*  <- exact fit\n", out)
    assert "chosen: l = 1, n = 2: log|R| = -inf" in out
    assert out.rstrip().endswith("refused (exact_fit): no model should be deployed from this data")
