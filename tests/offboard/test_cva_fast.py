"""The fast held-out path against references that share none of its shortcuts.

The fast path sums the window moments block by block in one pass, takes each fold's
fitting moments as the pooled moments less the few windows that touch its block, whitens
the folds by Cholesky factors and runs every fold's analysis and regressions as one
stacked call (:mod:`cvarl.offboard.identification.batched`). The references here stack
the windows explicitly and fit every fold on its own rows.
"""

import itertools

import numpy as np
import pytest

from cvarl.offboard.identification import folds
from cvarl.offboard.identification.batched import (
    stacked_canonical_weights,
    stacked_held_out_sums,
)
from cvarl.offboard.identification.canonical import canonical_analysis, canonical_weights
from cvarl.offboard.identification.folds import (
    _one_by_one,
    fold_edges,
    out_of_fold_logdets,
    scoring_rows,
)
from cvarl.offboard.identification.lagfit import analyse_lag, regression_rows, window_rows
from cvarl.offboard.identification.moments import Channels, lagged_moments
from cvarl.offboard.identification.windows import check_record, past_matrix, stack_rows
from cvarl.offboard.systems import held_random_inputs, random_system, simulate


def _record(seed: int, n_steps: int = 3000, q: int = 4, gaps: bool = False):
    rng = np.random.default_rng([42, seed])
    system = random_system(1 + seed % 6, 2, q, rng)
    u = held_random_inputs(n_steps, 2, rng)
    y = simulate(system, u, rng, noise_ratio=0.05)
    if gaps:  # out of view now and then, so windows and scoring rows differ inside blocks
        y[rng.choice(n_steps, n_steps // 50, replace=False)] = np.nan
    return check_record(u, y)


def _fold_windows(record, l, k):
    """Each fold's fitting window rows: the windows that do not touch its block."""
    rows = window_rows(record, l, k)
    edges = fold_edges(record)
    return [rows[(rows <= a - k) | (rows >= b + l)] for a, b in itertools.pairwise(edges)]


def _explicit_windows(record, rows, l, k):
    """(P, F, Uf) of the windows at ``rows``, stacked from the data."""
    P = past_matrix(record, rows, l)
    return P, stack_rows(record.y, rows, range(k)), stack_rows(record.u, rows, range(k))


@pytest.mark.parametrize("seed, gaps", [(0, False), (1, False), (2, True), (3, True)])
def test_block_pooled_window_moments_give_the_single_pass_correlations(seed, gaps):
    record = _record(seed, gaps=gaps)
    channels = Channels.of(record)
    reference = analyse_lag(record, channels, 4, 4, "larimore")
    fast = analyse_lag(record, channels, 4, 4, "larimore", fold_edges(record))
    assert len(fast.window_blocks) == 5
    assert sum(b.n_rows for b in fast.window_blocks) == reference.windows.n_rows
    np.testing.assert_allclose(fast.correlations, reference.correlations, rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed, gaps", [(0, False), (4, True)])
def test_stacked_fold_correlations_equal_the_explicit_windows_canonical_analysis(seed, gaps):
    record = _record(seed, gaps=gaps)
    channels = Channels.of(record)
    l = k = 3
    fit = analyse_lag(record, channels, l, k, "larimore", fold_edges(record))
    covs, seconds, references = [], [], []
    for rows in _fold_windows(record, l, k):
        moments = lagged_moments(channels, rows, -l, k - 1)
        covs.append(moments.cov)
        seconds.append(moments.second)
        references.append(canonical_analysis(*_explicit_windows(record, rows, l, k)))
        eigh, _ = canonical_weights(
            moments.cov,
            moments.second,
            moments.past(l),
            moments.columns(range(k), False),
            moments.columns(range(k), True),
        )
        assert eigh.shape == (l * 6, l * 6)
    head = fit.windows
    stacked = stacked_canonical_weights(
        np.stack(covs),
        np.stack(seconds),
        head.past(l),
        head.columns(range(k), False),
        head.columns(range(k), True),
    )
    assert stacked is not None
    _, correlations = stacked
    for fold, reference in enumerate(references):
        np.testing.assert_allclose(correlations[fold], reference.correlations, rtol=0, atol=1e-10)


def _explicit_held_out_logdets(record, l, k):
    """log|R(n)| of the pooled held-out residuals, every fold fitted on its own rows."""
    q = record.q
    scored = regression_rows(record, l)
    edges = fold_edges(record)
    sums, count = None, 0
    windows = _fold_windows(record, l, k)
    for (start, stop), fit_rows in zip(itertools.pairwise(edges), windows, strict=True):
        analysis = canonical_analysis(*_explicit_windows(record, fit_rows, l, k))
        test = scored[(scored >= start) & (scored < stop)]
        train = scored[(scored < start) | (scored >= stop + l)]

        def regressors(rows, n, analysis=analysis):
            z = (past_matrix(record, rows, l) - analysis.p_mean) @ analysis.J[:n].T
            return np.column_stack([np.ones(rows.size), record.u[rows], z])

        n_max = analysis.correlations.size
        if sums is None:
            sums = np.zeros((n_max, q, q))
        for n in range(1, n_max + 1):
            coef, *_ = np.linalg.lstsq(regressors(train, n), record.y[train], rcond=None)
            e = record.y[test] - regressors(test, n) @ coef
            sums[n - 1] += e.T @ e
        count += test.size
    return np.array([np.linalg.slogdet(s / count)[1] for s in sums]), count


@pytest.mark.parametrize("seed, gaps", [(5, False), (6, True)])
def test_fast_held_out_scores_equal_explicit_per_fold_fits(seed, gaps, monkeypatch):
    record = _record(seed, n_steps=2500, q=3, gaps=gaps)
    channels = Channels.of(record)
    l = k = 3
    fit = analyse_lag(record, channels, l, k, "larimore", fold_edges(record))
    rows = scoring_rows(record, channels, l, "held_out", fit)
    stacked = []

    def spy(*args):
        stacked.append(stacked_held_out_sums(*args))
        return stacked[-1]

    monkeypatch.setattr(folds, "stacked_held_out_sums", spy)
    fast, n_scored = out_of_fold_logdets(record, channels, fit, rows, "larimore")
    assert len(stacked) == 1 and stacked[0] is not None  # the stacked path, no fallback
    reference, count = _explicit_held_out_logdets(record, l, k)
    assert n_scored == count
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-10)


def test_stacked_folds_equal_the_folds_fitted_one_by_one():
    record = _record(7, n_steps=4000, q=8)
    channels = Channels.of(record)
    l = k = 5
    fit = analyse_lag(record, channels, l, k, "larimore", fold_edges(record))
    rows = scoring_rows(record, channels, l, "held_out", fit)
    fast, _ = out_of_fold_logdets(record, channels, fit, rows, "larimore")
    cuts = [(fit.window_rows > f.start - k) & (fit.window_rows < f.stop + l) for f in rows.folds]
    one_by_one = _one_by_one(record, channels, fit, rows, "larimore", cuts)
    np.testing.assert_allclose(fast, one_by_one, rtol=0, atol=1e-10)


def test_scoring_rows_from_the_window_blocks_equal_a_pass_of_their_own():
    record = _record(8, gaps=True)
    channels = Channels.of(record)
    fit = analyse_lag(record, channels, 4, 4, "larimore", fold_edges(record))
    shared = scoring_rows(record, channels, 4, "held_out", fit)
    own = scoring_rows(record, channels, 4, "held_out")
    assert shared.moments.n_rows == own.moments.n_rows == regression_rows(record, 4).size
    np.testing.assert_allclose(shared.moments.cov, own.moments.cov, rtol=0, atol=1e-12)
    for a, b in zip(shared.folds, own.folds, strict=True):
        assert (a.start, a.stop, a.test.n_rows, a.train.n_rows) == (
            b.start,
            b.stop,
            b.test.n_rows,
            b.train.n_rows,
        )
        np.testing.assert_allclose(a.train.cov, b.train.cov, rtol=0, atol=1e-12)
