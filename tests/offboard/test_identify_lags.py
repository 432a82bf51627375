"""The lag search stops at the largest lag the data supports instead of failing."""

import logging

import numpy as np
import pytest
from identify_helpers import inputs_held_through_every_long_window

from cvarl.offboard.cva import fit_cva, identify
from cvarl.offboard.systems import held_random_inputs, random_system, simulate
from cvarl.shared.errors import IdentificationError, SingularDataError


def _data(n_steps: int, order: int, q: int, seed: int = 0, noise_ratio: float = 0.1):
    rng = np.random.default_rng(seed)
    system = random_system(order, 2, q, rng)
    u = held_random_inputs(n_steps, 2, rng, hold_steps=(1, 10))
    return u, simulate(system, u, rng, noise_ratio=noise_ratio)


@pytest.mark.parametrize("scoring", ["in_sample", "out_of_fold"])
def test_n500_q8_lmax8_returns_a_model_and_the_table_says_where_the_search_stopped(scoring, caplog):
    u, y = _data(500, 3, 8)
    with caplog.at_level(logging.WARNING, logger="cvarl.offboard.identification.search"):
        result = identify(u, y, l_max=8, scoring=scoring)
    assert result.l_supported >= 1 and result.l_supported < 8
    last = result.table[-1]
    assert last.l == result.l_supported
    assert f"the data supports l <= {result.l_supported}" in last.note
    assert last.note == result.stop_reason
    assert all(row.note == "" for row in result.table[:-1])
    assert f"lag search stopped at l = {last.l}" in result.format_table()
    assert result.model.l <= result.l_supported and result.model.n >= 1
    assert any(f"lowered to l={result.l_supported}" in r.message for r in caplog.records)


def test_the_supported_lag_is_the_largest_that_fit_cva_accepts():
    u, y = _data(400, 2, 2)
    result = identify(u, y, l_max=200, scoring="in_sample")
    top = result.l_supported
    assert top > 1 and top < 200
    fit_cva(u, y, l=top, scoring="in_sample")  # fits
    with pytest.raises(IdentificationError, match=rf"too few usable windows for l={top + 1}"):
        fit_cva(u, y, l=top + 1, scoring="in_sample")


def test_every_episode_counts_toward_the_supported_lag():
    u, y = _data(1200, 2, 4)
    episode = np.repeat(np.arange(12), 100)
    whole = identify(u, y, l_max=30)
    split = identify(u, y, l_max=30, episode=episode)
    # Each episode of 100 rows loses l + k - 1 windows at its ends: fewer lags fit.
    assert split.l_supported > 1 and split.l_supported < whole.l_supported
    assert max(row.l for row in split.table) <= split.l_supported


def test_a_search_that_ends_on_the_criterion_or_l_max_says_so():
    u, y = _data(4000, 2, 2, noise_ratio=0.01)
    result = identify(u, y, l_max=8)
    assert result.l_supported == 8
    assert "did not fall" in result.stop_reason or result.stop_reason == "reached l_max=8"
    assert identify(u, y, l_max=1).stop_reason == "reached l_max=1"


@pytest.mark.parametrize(
    ("n_rows", "episode", "scoring", "message"),
    [
        (30, None, "in_sample", r"not even l = 1 fits .*\(30 rows.*one episode of 35 rows"),
        (60, np.repeat(np.arange(30), 2), "in_sample", r"30 episode\(s\).* got 30"),
        (38, None, "out_of_fold", r"not even l = 1 fits .*scoring='out_of_fold'.*held out"),
    ],
)
def test_only_when_not_even_l1_fits_does_identify_fail_naming_the_rows_needed(
    n_rows, episode, scoring, message
):
    u, y = _data(n_rows, 1, 2)
    with pytest.raises(IdentificationError, match=message):
        identify(u, y, episode=episode, scoring=scoring)


def test_a_lag_whose_windows_are_singular_ends_the_search_at_the_lag_below():
    u, y = inputs_held_through_every_long_window(np.random.default_rng(0))
    with pytest.raises(SingularDataError, match=r"past vector .* no variance"):
        fit_cva(u, y, l=2)
    result = identify(u, y, l_max=4)
    assert (result.model.l, result.l_supported) == (1, 1)
    assert result.stop_reason.startswith("l_max=4 asked, but the data supports l <= 1: at l=2")
    assert "lag_at_boundary" in [flag.kind for flag in result.flags]
    assert max(row.l for row in result.table) == 1
