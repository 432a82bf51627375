"""Held-out and out-of-fold order scores: residuals of fits that did not see their rows.

The rows are cut into :data:`FOLDS` contiguous blocks in time (:func:`fold_edges`,
:func:`fold_blocks`). For each block the canonical analysis and the order regressions are
fitted without it and scored on it (:func:`out_of_fold_logdets`); :func:`held_out_sums`
sums every order's held-out residual products from one pair of train and test moments.

No fold makes a pass over the data. The one pass that sums the windows' moments sums
them block by block (``LagFit.window_blocks``); a fold's fitting moments are the pooled
moments less its block's and the few windows on either side that reach into it. The
scoring rows' moments are summed by block once per search (:func:`scoring_rows`; from
the window blocks themselves when the scoring lag is the lag's own, as in
:func:`~cvarl.offboard.identification.search.fit_cva`), and every lag's folds share them.
The folds of a lag are then analysed and scored as one stacked computation
(:mod:`~cvarl.offboard.identification.batched`), one by one where that cannot prove them
regular. :func:`scored_logdets` picks in-sample
(:func:`~cvarl.offboard.identification.orders.order_logdets`) or out-of-fold scores by
the scoring's name.

Names: x = [u; z] the regressors of the order search, L its train Cholesky factor, B =
L^-1 Cxy, w = L^-1 (x - x_train) the whitened regressors, W the test sums of products.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from cvarl.offboard.identification.batched import stacked_held_out_sums
from cvarl.offboard.identification.lagfit import (
    LagFit,
    analyse_windows,
    regression_rows,
    windows_needed,
)
from cvarl.offboard.identification.moments import (
    Channels,
    LaggedMoments,
    block_moments,
    lagged_moments,
    pooled,
)
from cvarl.offboard.identification.orders import (
    check_scoring_rows,
    logdets_in_units,
    order_logdets,
    order_moments,
    regressor_names,
)
from cvarl.offboard.identification.rank import checked_cholesky
from cvarl.offboard.identification.windows import Record
from cvarl.shared.errors import IdentificationError, SingularDataError

__all__ = [
    "FOLDS",
    "Fold",
    "ScoringRows",
    "fold_blocks",
    "fold_edges",
    "held_out_sums",
    "in_fold",
    "out_of_fold_logdets",
    "scored_logdets",
    "scoring_rows",
]

#: Number of contiguous time blocks of ``scoring="out_of_fold"`` and ``"held_out"``.
FOLDS = 5


def held_out_sums(
    fit: LagFit, train: LaggedMoments, test: LaggedMoments, channels: Channels
) -> NDArray[np.float64]:
    """Return, for n = 1 .. n_max, the sum over ``test`` of e e^T, e the held-out residual.

    The regression of y(t) on [1; u(t); z_1..n(t)] is fitted on ``train``. With the
    train covariance of x = [u; z] = L L^T, the whitened regressors w = L^-1 (x - x_train)
    are nested (w_i depends on x_1..x_i only), so the order-n prediction of
    y - y_train is sum_{i < m+n} w_i b_i, b_i the rows of B = L^-1 Cxy. Over the test rows,
    with W the sums of the products of [w; y - y_train],

        sum e e^T = W_yy + sum_{i < m+n} [b_i d_i^T + d_i b_i^T + W_ii b_i b_i^T],
        d_i = sum_{j < i} W_ij b_j - W_iy,

    one cumulative sum for every order at once.
    """
    m = channels.m
    train_mean, train_C = order_moments(fit, train)
    test_mean, test_C = order_moments(fit, test)
    p = m + fit.n_max
    L = checked_cholesky(
        train_C[:p, :p], f"out-of-fold order search at l={fit.l}", regressor_names(fit, m)
    )
    B = solve_triangular(L, train_C[:p, p:], lower=True)
    shift = test_mean - train_mean
    X = test_C + np.outer(shift, shift)  # mean products about the train means
    half = solve_triangular(L, X[:p], lower=True)  # L^-1 X_x.
    W_ww = solve_triangular(L, half[:, :p].T, lower=True)  # L^-1 X_xx L^-T
    D = np.tril(W_ww, -1) @ B - half[:, p:]
    steps = B[:, :, None] * D[:, None, :]
    steps = (
        steps
        + steps.transpose(0, 2, 1)
        + np.diag(W_ww)[:, None, None] * (B[:, :, None] * B[:, None, :])
    )
    return test.n_rows * (X[p:, p:] + np.cumsum(steps, axis=0)[m:p])


def fold_edges(record: Record) -> NDArray[np.intp]:
    """Return the ``FOLDS + 1`` edges of the contiguous time blocks of the held-out folds."""
    return np.linspace(0, record.u.shape[0], FOLDS + 1).astype(np.intp)


def fold_blocks(
    record: Record, score_lag: int
) -> Iterator[tuple[int, int, Record, NDArray[np.intp]]]:
    """Yield (start, stop, rest, test_rows) for each of the ``FOLDS`` time blocks.

    ``rest`` is the record with rows start .. stop-1 marked not visible; ``test_rows`` are
    the block's rows with a full past of ``score_lag`` steps (possibly none).
    """
    scored = regression_rows(record, score_lag)
    for start, stop in itertools.pairwise(fold_edges(record)):
        held_out = np.zeros(record.u.shape[0], dtype=bool)
        held_out[start:stop] = True
        rest = Record(
            u=record.u, y=record.y, episode=record.episode, visible=record.visible & ~held_out
        )
        yield int(start), int(stop), rest, scored[(scored >= start) & (scored < stop)]


@dataclass(frozen=True)
class Fold:
    """One held-out time block's scoring moments.

    Attributes:
        start: First row of the block.
        stop: One past its last row.
        test: Moments of the block's scoring rows (a full past of ``score_lag``).
        train: Moments of the other scoring rows, less the ``score_lag`` rows after the
            block (their past reaches into it).
    """

    start: int
    stop: int
    test: LaggedMoments
    train: LaggedMoments


@dataclass(frozen=True)
class ScoringRows:
    """The rows every order of every lag is scored on: a full past of ``score_lag`` steps.

    Attributes:
        score_lag: The past every scoring row has (l_top in :func:`identify`'s search).
        moments: Their moments over lags -score_lag .. 0.
        folds: Each block's test and train moments for the held-out scorings (blocks
            without scoring rows left out); empty for in-sample scoring.
    """

    score_lag: int
    moments: LaggedMoments
    folds: tuple[Fold, ...] = ()


def scoring_rows(
    record: Record,
    channels: Channels,
    score_lag: int,
    scoring: str,
    fit: LagFit | None = None,
) -> ScoringRows:
    """Return the scoring rows' moments, split into the held-out blocks unless in sample.

    Held out, one pass sums each block's moments (:func:`block_moments`); their pool is
    the moments of all scoring rows, and a fold's train moments are that pool less the
    block's and the few rows after it, so every lag's folds share them. Given the fit of
    lag ``score_lag`` with its window blocks, no pass is needed: lags -l .. 0 of a block's
    windows are the block's scoring rows, less the few whose future is not all there
    (the record's last k - 1 rows), which are summed on their own.
    """
    rows = regression_rows(record, score_lag)
    if scoring == "in_sample":
        return ScoringRows(score_lag, lagged_moments(channels, rows, -score_lag, 0))
    edges = fold_edges(record)
    if fit is not None and fit.window_blocks and fit.l == score_lag:
        tests = tuple(
            _scoring_block(channels, fit, block, rows, int(start), int(stop))
            for block, (start, stop) in enumerate(itertools.pairwise(edges))
        )
    else:
        tests = block_moments(channels, rows, -score_lag, 0, edges)
    moments = pooled(tests)
    folds = []
    for start, stop, test in zip(edges[:-1], edges[1:], tests, strict=True):
        if test.n_rows == 0:
            continue
        margin = rows[(rows >= stop) & (rows < stop + score_lag)]
        train = moments.minus(test).minus(lagged_moments(channels, margin, -score_lag, 0))
        folds.append(Fold(int(start), int(stop), test, train))
    return ScoringRows(score_lag, moments, tuple(folds))


def _scoring_block(
    channels: Channels, fit: LagFit, block: int, rows: NDArray[np.intp], start: int, stop: int
) -> LaggedMoments:
    """Return the moments of the scoring ``rows`` in start .. stop-1 from ``fit``'s windows.

    Every window row has a full past of l steps, so it is a scoring row; the scoring rows
    that are not window rows are summed on their own.
    """
    own = fit.window_blocks[block].restricted(-fit.l, 0)
    inside = rows[(rows >= start) & (rows < stop)]
    windows = fit.window_rows
    extra = np.setdiff1d(inside, windows[(windows >= start) & (windows < stop)], assume_unique=True)
    if extra.size == 0:
        return own
    return own.plus(lagged_moments(channels, extra, -fit.l, 0))


@contextlib.contextmanager
def in_fold(l: int, start: int, stop: int) -> Iterator[None]:
    """Name the fold in a :class:`SingularDataError` raised while fitting it."""
    try:
        yield
    except SingularDataError as err:
        raise SingularDataError(
            f"the fold fitted at l={l} with rows {start}..{stop - 1} held out: {err}"
        ) from err


def _cut_windows(
    channels: Channels, fit: LagFit, block: int, touching: NDArray[np.bool_], start: int
) -> LaggedMoments:
    """Return the moments of the windows of ``fit`` that touch fold ``block``'s rows.

    From the block's own windows (``fit.window_blocks``) plus the few before and after it
    whose span reaches into it; without blocks, from the windows themselves.
    """
    l, k, rows = fit.l, fit.k, fit.window_rows
    if not fit.window_blocks:
        return lagged_moments(channels, rows[touching], -l, k - 1)
    own = fit.window_blocks[block]  # the windows at rows start .. stop-1
    edge = rows[touching]
    first = int(np.searchsorted(edge, start))
    edge = np.concatenate([edge[:first], edge[first + own.n_rows :]])
    if edge.size == 0:
        return own
    return own.plus(lagged_moments(channels, edge, -l, k - 1))


def out_of_fold_logdets(
    record: Record,
    channels: Channels,
    fit: LagFit,
    scoring: ScoringRows,
    variant: str,
) -> tuple[NDArray[np.float64], int]:
    """Return out-of-fold log|R(n)| for the lag of ``fit`` and the number of residuals pooled.

    The rows are cut into ``FOLDS`` contiguous blocks in time. For each block the
    canonical analysis and the regressions are fitted on the record with that block
    marked not visible (so no fitting window touches it: windows straddling a block
    boundary are dropped), and scored on the block's rows with a full past of
    ``scoring.score_lag`` steps (their past may reach into the fitting data; their y(t)
    never does). R(n) is the covariance of the pooled held-out residuals, in the units
    of y.

    Each fold's fitting moments are the all-rows moments minus those of the rows it drops
    (:meth:`LaggedMoments.minus`), the block's own taken from the one pass that summed all
    (``fit.window_blocks``, ``scoring.folds``), so the folds cost no pass over the data of
    their own. The folds' canonical analyses whiten by Cholesky factors
    (:func:`~cvarl.offboard.identification.canonical.canonical_weights`): their scores
    depend on the variates' nested subspaces only. All folds run as one stacked
    computation (:func:`~cvarl.offboard.identification.batched.stacked_held_out_sums`)
    when every fold has enough windows and scoring rows and is proved regular; otherwise
    fold by fold, which raises the first fold's problem by name.
    """
    l, k = fit.l, fit.k
    q = channels.d - channels.m
    if not scoring.folds:
        raise IdentificationError(
            f"out-of-fold scoring at l={l}: no rows with a full past of {scoring.score_lag} "
            f"steps; record more data or lower l"
        )
    n_scored = sum(fold.test.n_rows for fold in scoring.folds)
    need = windows_needed(record, l, k)
    rows = fit.window_rows
    # Windows t-l .. t+k-1 that touch each block: start - k < t < stop + l.
    touching = [(rows > f.start - k) & (rows < f.stop + l) for f in scoring.folds]
    regular = all(rows.size - np.count_nonzero(t) >= need for t in touching) and all(
        f.train.n_rows > 1 + channels.m + fit.n_max + q for f in scoring.folds
    )
    if regular:  # every fold at once, unless one is not proved regular
        edges = list(fold_edges(record))
        windows = [
            fit.windows.minus(_cut_windows(channels, fit, edges.index(f.start), t, f.start))
            for f, t in zip(scoring.folds, touching, strict=True)
        ]
        total = stacked_held_out_sums(
            fit,
            windows,
            [f.train for f in scoring.folds],
            [f.test for f in scoring.folds],
            variant,
            channels.m,
        )
        if total is not None:
            return logdets_in_units(total / n_scored, channels), n_scored
    return _one_by_one(record, channels, fit, scoring, variant, touching), n_scored


def _one_by_one(
    record: Record,
    channels: Channels,
    fit: LagFit,
    scoring: ScoringRows,
    variant: str,
    touching: list[NDArray[np.bool_]],
) -> NDArray[np.float64]:
    """Return :func:`out_of_fold_logdets`'s log|R(n)|, fold by fold, naming what fails."""
    l, k = fit.l, fit.k
    edges = list(fold_edges(record))
    need = windows_needed(record, l, k)
    rows = fit.window_rows
    folds: list[tuple[LagFit, Fold]] = []
    for fold, cut_rows in zip(scoring.folds, touching, strict=True):
        start, stop = fold.start, fold.stop
        n_cut = int(np.count_nonzero(cut_rows))
        if rows.size - n_cut < need:
            raise IdentificationError(
                f"out-of-fold scoring at l={l}, k={k}: with rows {start}..{stop - 1} held out "
                f"{rows.size - n_cut} usable windows remain, need at least {need}; record "
                f"more data or lower l"
            )
        with in_fold(l, start, stop):
            cut = _cut_windows(channels, fit, edges.index(start), cut_rows, start)
            fitted = analyse_windows(
                fit.windows.minus(cut), rows[~cut_rows], l, k, variant, whitening="cholesky"
            )
        check_scoring_rows(fitted, fold.train, channels)
        folds.append((fitted, fold))
    # Orders every fold has variates for (fewer than fit.n_max only on singular data).
    n_max = min([fit.n_max, *(fitted.n_max for fitted, _ in folds)])
    total = np.zeros((n_max, channels.d - channels.m, channels.d - channels.m))
    for fitted, fold in folds:
        with in_fold(l, fold.start, fold.stop):
            total += held_out_sums(
                dataclasses.replace(fitted, n_max=n_max), fold.train, fold.test, channels
            )
    n_scored = sum(fold.test.n_rows for _, fold in folds)
    return logdets_in_units(total / n_scored, channels)


def scored_logdets(
    record: Record,
    channels: Channels,
    fit: LagFit,
    rows: ScoringRows,
    variant: str,
    scoring: str,
) -> tuple[NDArray[np.float64], int]:
    """Return log|R(n)| for every order of ``fit`` and the number of residuals behind it.

    ``rows`` are those with a full past of ``rows.score_lag`` steps (:func:`scoring_rows`
    of the same scoring): in-sample scoring fits and scores on them; out-of-fold scoring
    scores the same rows, each from a fit that did not see its block.
    """
    if scoring == "in_sample":
        return order_logdets(fit, rows.moments, channels), rows.moments.n_rows
    return out_of_fold_logdets(record, channels, fit, rows, variant)
