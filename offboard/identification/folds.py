"""Held-out and out-of-fold order scores: residuals of fits that did not see their rows.

The rows are cut into :data:`FOLDS` contiguous blocks in time (:func:`fold_blocks`). For
each block the canonical analysis and the order regressions are fitted without it and
scored on it (:func:`out_of_fold_logdets`); :func:`held_out_sums` sums every order's
held-out residual products from one pair of train and test moments. Each fold's fitting
moments are the all-rows moments minus the dropped rows', so the folds together cost
about one more pass over the data. :func:`scored_logdets` picks in-sample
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

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from cvarl.offboard.identification.lagfit import (
    LagFit,
    analyse_windows,
    regression_rows,
    windows_needed,
)
from cvarl.offboard.identification.moments import Channels, LaggedMoments, lagged_moments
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
    "fold_blocks",
    "held_out_sums",
    "in_fold",
    "out_of_fold_logdets",
    "scored_logdets",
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


def fold_blocks(
    record: Record, score_lag: int
) -> Iterator[tuple[int, int, Record, NDArray[np.intp]]]:
    """Yield (start, stop, rest, test_rows) for each of the ``FOLDS`` time blocks.

    ``rest`` is the record with rows start .. stop-1 marked not visible; ``test_rows`` are
    the block's rows with a full past of ``score_lag`` steps (possibly none).
    """
    scored = regression_rows(record, score_lag)
    edges = np.linspace(0, record.u.shape[0], FOLDS + 1).astype(np.intp)
    for start, stop in itertools.pairwise(edges):
        held_out = np.zeros(record.u.shape[0], dtype=bool)
        held_out[start:stop] = True
        rest = Record(
            u=record.u, y=record.y, episode=record.episode, visible=record.visible & ~held_out
        )
        yield int(start), int(stop), rest, scored[(scored >= start) & (scored < stop)]


@contextlib.contextmanager
def in_fold(l: int, start: int, stop: int) -> Iterator[None]:
    """Name the fold in a :class:`SingularDataError` raised while fitting it."""
    try:
        yield
    except SingularDataError as err:
        raise SingularDataError(
            f"the fold fitted at l={l} with rows {start}..{stop - 1} held out: {err}"
        ) from err


def out_of_fold_logdets(
    record: Record,
    channels: Channels,
    fit: LagFit,
    scoring_moments: LaggedMoments,
    variant: str,
    score_lag: int,
) -> tuple[NDArray[np.float64], int]:
    """Return out-of-fold log|R(n)| for the lag of ``fit`` and the number of residuals pooled.

    The rows are cut into ``FOLDS`` contiguous blocks in time. For each block the
    canonical analysis and the regressions are fitted on the record with that block
    marked not visible (so no fitting window touches it: windows straddling a block
    boundary are dropped), and scored on the block's rows with a full past of
    ``score_lag`` steps (their past may reach into the fitting data; their y(t) never
    does). R(n) is the covariance of the pooled held-out residuals, in the units of y.

    ``scoring_moments`` are those of every row with a full past of ``score_lag``. Each
    fold's fitting moments are the all-rows moments minus those of the rows it drops
    (:meth:`LaggedMoments.minus`), so the folds together cost about one more pass over
    the data, not five.
    """
    l, k = fit.l, fit.k
    scored = regression_rows(record, score_lag)
    edges = np.linspace(0, record.u.shape[0], FOLDS + 1).astype(np.intp)
    need = windows_needed(record, l, k)
    folds: list[tuple[LagFit, LaggedMoments, LaggedMoments, tuple[int, int]]] = []
    for start, stop in itertools.pairwise(edges):
        test_rows = scored[(scored >= start) & (scored < stop)]
        if test_rows.size == 0:
            continue
        # Windows t-l .. t+k-1 that touch the block: start - k < t < stop + l.
        rows = fit.window_rows
        touching = (rows > start - k) & (rows < stop + l)
        cut = rows[touching]
        if rows.size - cut.size < need:
            raise IdentificationError(
                f"out-of-fold scoring at l={l}, k={k}: with rows {start}..{stop - 1} held out "
                f"{rows.size - cut.size} usable windows remain, need at least {need}; record "
                f"more data or lower l"
            )
        with in_fold(l, start, stop):
            fold = analyse_windows(
                fit.windows.minus(lagged_moments(channels, cut, -l, k - 1)),
                rows[~touching],
                l,
                k,
                variant,
            )
        test = lagged_moments(channels, test_rows, -score_lag, 0)
        margin = scored[(scored >= stop) & (scored < stop + score_lag)]
        train = scoring_moments.minus(test).minus(lagged_moments(channels, margin, -score_lag, 0))
        check_scoring_rows(fold, train, channels)
        folds.append((fold, train, test, (int(start), int(stop))))
    if not folds:
        raise IdentificationError(
            f"out-of-fold scoring at l={l}: no rows with a full past of {score_lag} steps; "
            f"record more data or lower l"
        )
    # Orders every fold has variates for (fewer than fit.n_max only on singular data).
    n_max = min([fit.n_max, *(fold.n_max for fold, _, _, _ in folds)])
    total = np.zeros((n_max, channels.d - channels.m, channels.d - channels.m))
    for fold, train, test, (start, stop) in folds:
        with in_fold(l, start, stop):
            total += held_out_sums(dataclasses.replace(fold, n_max=n_max), train, test, channels)
    n_scored = sum(test.n_rows for _, _, test, _ in folds)
    return logdets_in_units(total / n_scored, channels), n_scored


def scored_logdets(
    record: Record,
    channels: Channels,
    fit: LagFit,
    moments: LaggedMoments,
    score_lag: int,
    variant: str,
    scoring: str,
) -> tuple[NDArray[np.float64], int]:
    """Return log|R(n)| for every order of ``fit`` and the number of residuals behind it.

    ``moments`` are those of the rows with a full past of ``score_lag`` steps: in-sample
    scoring fits and scores on them; out-of-fold scoring scores the same rows, each from
    a fit that did not see its block.
    """
    if scoring == "in_sample":
        return order_logdets(fit, moments, channels), moments.n_rows
    return out_of_fold_logdets(record, channels, fit, moments, variant, score_lag)
