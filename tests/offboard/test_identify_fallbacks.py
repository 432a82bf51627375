"""``identify`` falls back to in-sample scoring and caps the deployed order by itself.

Two records built by hand, singular in two ways: a lag whose windows are singular on all
rows (the search stops at the lag below; no fallback), and a held-out fold where one input
has no variance though all rows fit (the search runs again in sample, flagged
``scoring_fallback``). ``identify``, ``cvarl identify`` on the same data and the trainer's
``identify_objects`` must agree on the orders and the flag.
"""

import re

import numpy as np
import pytest
from identify_helpers import (
    input_varying_in_the_first_fifth_only,
    inputs_held_through_every_long_window,
)

from cvarl.offboard.cva import DegenerateDataError, fit_cva, identify
from cvarl.offboard.experiments.table1_work import identify_fitting
from cvarl.offboard.identification.flags import DEFAULT_REFUSALS, KINDS
from cvarl.offboard.systems import held_random_inputs, random_system, simulate
from cvarl.offboard.trainer.learning import RefitJob, TrainSettings, identify_objects
from cvarl.shared.cli import main
from cvarl.shared.errors import IdentificationError, SingularDataError

_FOLD = r"the fold fitted at l=1 with rows 0\.\.299 held out: past vector"


@pytest.fixture(scope="module")
def fold_singular():
    return input_varying_in_the_first_fifth_only(np.random.default_rng(0))


@pytest.fixture(scope="module")
def lag_singular():
    return inputs_held_through_every_long_window(np.random.default_rng(0))


def _kinds(result):
    return [flag.kind for flag in result.flags]


def _cli(tmp_path, capsys, argv, **arrays):
    path = tmp_path / "record.npz"
    np.savez(path, **arrays)
    capsys.readouterr()
    code = main(["identify", str(path), *argv])
    out = capsys.readouterr().out
    chosen = re.search(r"^chosen: l = (\d+), n = (\d+):", out, re.MULTILINE)
    assert chosen is not None, out
    return code, (int(chosen[1]), int(chosen[2])), out


def _job(u, y, episode, **settings):
    n = len(u)
    return RefitJob(
        robot="r1",
        task="shoot",
        version=1,
        u=u,
        y=y,
        episode=episode,
        reward=np.zeros(n),
        terminal=np.zeros(n, bool),
        actions=np.zeros(n, np.int64),
        settings=TrainSettings(l_max=2, **settings),
    )


@pytest.mark.parametrize("scoring", ["held_out", "out_of_fold"])
def test_a_singular_held_out_fold_falls_back_to_the_in_sample_search(fold_singular, scoring):
    u, y, episode = fold_singular
    with pytest.raises(SingularDataError, match=_FOLD):
        fit_cva(u, y, l=1, episode=episode, scoring=scoring)  # fit_cva does not fall back
    result = identify(u, y, l_max=2, episode=episode, scoring=scoring)
    in_sample = identify(u, y, l_max=2, episode=episode, scoring="in_sample")
    assert result.scoring == "in_sample"
    assert _kinds(result) == ["scoring_fallback", *_kinds(in_sample)]
    fallback = result.flags[0]
    assert not fallback.refuses
    assert re.match(rf"{scoring} scoring could not run \({_FOLD}", fallback.message)
    assert "chosen in sample" in fallback.message
    assert result.table == in_sample.table
    assert (result.model.l, result.model.n) == (in_sample.model.l, in_sample.model.n) == (2, 2)
    np.testing.assert_array_equal(result.model.A, in_sample.model.A)
    assert "in sample on the" in result.describe_choice()
    assert str(fallback) in result.format_table()


def test_the_fallback_is_logged_as_a_warning(fold_singular, caplog):
    u, y, episode = fold_singular
    identify(u, y, l_max=2, episode=episode)
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any(m.startswith("identify: warning (scoring_fallback): held_out") for m in warnings)


def test_a_caller_that_must_not_get_an_in_sample_choice_refuses_the_fallback(fold_singular):
    u, y, episode = fold_singular
    assert "scoring_fallback" in KINDS and "scoring_fallback" not in DEFAULT_REFUSALS
    with pytest.raises(DegenerateDataError, match=r"scoring_fallback: held_out scoring") as err:
        identify(u, y, l_max=2, episode=episode, refuse=(*DEFAULT_REFUSALS, "scoring_fallback"))
    assert [flag.kind for flag in err.value.flags] == ["scoring_fallback"]
    assert err.value.result.scoring == "in_sample"


def test_data_singular_on_all_rows_is_still_refused_by_the_in_sample_search(fold_singular):
    u, y, episode = fold_singular
    held = u.copy()
    held[:, 1] = 0.5  # u1 never varies
    with pytest.raises(SingularDataError, match=r"past vector .* column\(s\) \[1\]") as err:
        identify(held, y, l_max=2, episode=episode)
    assert isinstance(err.value.__cause__, SingularDataError)  # the held-out search's error
    assert "held out" not in str(err.value)


def test_a_lag_singular_on_all_rows_stops_the_search_without_a_fallback(lag_singular):
    u, y = lag_singular
    result = identify(u, y, l_max=4)
    assert result.scoring == "held_out" and "scoring_fallback" not in _kinds(result)
    assert (result.model.l, result.l_supported) == (1, 1)


@pytest.mark.parametrize("shape", ["fold_singular", "lag_singular"])
def test_cvarl_identify_reports_the_orders_and_flags_identify_finds(
    tmp_path, capsys, request, shape
):
    data = request.getfixturevalue(shape)
    arrays = dict(zip(("u", "y", "episode"), data, strict=False))
    result = identify(**arrays, l_max=2)
    code, chosen, out = _cli(tmp_path, capsys, ["--l-max", "2"], **arrays)
    assert code == 0
    assert chosen == (result.model.l, result.model.n)
    for flag in result.flags:
        assert str(flag) in out
    fell_back = "warning (scoring_fallback): held_out scoring could not run" in out
    assert fell_back == (shape == "fold_singular")
    assert "deployed:" not in out


def test_cvarl_identify_prints_the_deployed_model_below_its_cap(tmp_path, capsys, fold_singular):
    u, y, episode = fold_singular
    code, chosen, out = _cli(
        tmp_path, capsys, ["--l-max", "2", "--n-deployed-max", "1"], u=u, y=y, episode=episode
    )
    assert (code, chosen) == (0, (2, 2))
    assert "deployed: l = 2, n = 1 (n_deployed_max = 1, below the chosen n = 2)" in out


def test_table_1s_out_of_fold_column_gets_the_in_sample_choice_flagged(fold_singular):
    u, y, episode = fold_singular
    result, limit = identify_fitting(
        u, y, episode, l_max=2, lag_rule="aic", variant="larimore", scoring="out_of_fold"
    )
    in_sample = identify(u, y, l_max=2, episode=episode, scoring="in_sample")
    assert limit == 2 and result.scoring == "in_sample"
    assert (result.model.l, result.model.n) == (in_sample.model.l, in_sample.model.n)
    assert _kinds(result)[0] == "scoring_fallback"


@pytest.mark.parametrize("shape", ["fold_singular", "lag_singular"])
def test_the_trainer_deploys_the_orders_identify_chooses(request, shape):
    data = request.getfixturevalue(shape)
    u, y = data[:2]
    episode = data[2] if len(data) == 3 else np.zeros(len(u), np.int64)
    rng = np.random.default_rng(1)  # a goal has 8 features: mixtures of the ball's, noisier
    goal = y @ rng.standard_normal((2, 8)) + 0.05 * rng.standard_normal((len(y), 8))
    job = _job(u, {"ball": y, "goal": goal}, episode, state_dims_max={"ball": 4, "goal": 1})
    estimators, orders = identify_objects(job)
    for name, estimator in zip(("ball", "goal"), estimators, strict=True):
        result = identify(u, job.y[name], l_max=2, episode=episode)
        o = orders[name]
        assert (o["l"], o["n"], o["samples"]) == (result.model.l, result.model.n, result.n_samples)
        assert o["flags"] == _kinds(result)
        assert o["notes"] == [str(flag) for flag in result.flags]
        assert ("scoring_fallback" in o["flags"]) == (shape == "fold_singular")
        cap = job.settings.state_dims_max[name]
        assert o["n_deployed"] == min(result.model.n, cap) == estimator.n
        deployed = fit_cva(
            u, job.y[name], l=o["l"], n=o["n_deployed"], episode=episode, scoring=result.scoring
        )
        np.testing.assert_allclose(estimator.U_n, deployed.U_n, rtol=1e-10, atol=1e-12)


def test_a_capped_order_is_the_chosen_lag_refitted_at_the_cap():
    rng = np.random.default_rng(3)
    u = held_random_inputs(3000, 2, rng, hold_steps=(1, 10))
    y = simulate(random_system(4, 2, 3, rng), u, rng, noise_ratio=0.05)
    free = identify(u, y, l_max=3)
    capped = identify(u, y, l_max=3, n_deployed_max=2)
    assert free.model.n > 2 and free.capped_model is None and free.deployed is free.model
    assert capped.table == free.table and capped.model.n == free.model.n  # AIC's choice stays
    assert capped.n_deployed == capped.deployed.n == capped.capped_model.n == 2
    refit = fit_cva(u, y, l=free.model.l, n=2)
    for name in ("A", "B", "C", "D", "U_n", "R"):
        np.testing.assert_allclose(
            getattr(capped.deployed, name), getattr(refit, name), rtol=1e-9, atol=1e-12
        )
    assert capped.deployed.aic == refit.aic == capped.model.aic
    above = identify(u, y, l_max=3, n_deployed_max=free.model.n)
    assert above.capped_model is None and above.n_deployed == free.model.n
    assert above.describe_deployed() is None


@pytest.mark.parametrize("cap", [0, -1, 1.5, "2"])
def test_a_bad_cap_is_refused_naming_it(cap):
    u, y, episode = input_varying_in_the_first_fifth_only(np.random.default_rng(0), 500)
    with pytest.raises(IdentificationError, match=r"n_deployed_max: expected None or an int >= 1"):
        identify(u, y, episode=episode, n_deployed_max=cap)
