"""Fitting a CVA model and choosing its lag l and order n (Uchibe et al. 1998, §2.2-2.3).

:func:`fit_cva` identifies a model for one lag l: canonical analysis of the past against
the future (Larimore's CVA by default), then for every order n <= min(l(m+q), kq) a
least-squares fit of y(t) on [mu_1..n(t); u(t)] scored by an information criterion.
Everything comes from the moments of the stacked windows
(:mod:`~cvarl.offboard.identification.moments`): one pass over the CVA windows of a lag
gives the canonical analysis, one pass over the regression rows gives the order search
(the nested regressions on prefixes of the variates share one Cholesky factor, so all n
cost about as much as one) and the model's least squares. :func:`identify` analyses each
lag once and builds the chosen model from that analysis.

:func:`identify` runs the paper's §2.3 lag procedure: grow l from 1 and stop when the
criterion no longer decreases. All lags are scored on one common set of samples (those
with a full past of ``l_max`` steps), because criterion values over different samples do
not compare. The paper also stops as soon as log|R| < 0 (``lag_rule="paper"``); that
threshold depends on the units of y (pixels or metres move it), so the default rule
(``lag_rule="aic"``) keeps only the criterion test, which is unit-free: on common samples,
scaling y by a diagonal D shifts every log|R| by the same 2 log|D|.

Two decisions that every caller needs are :func:`identify`'s own, so the CLI, Table 1 and
the trainer make them alike: a held-out fold that is singular though all rows fit runs
the search again in sample (flag ``scoring_fallback``), and ``n_deployed_max`` refits the
chosen lag at a smaller deployed order (``result.deployed``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from cvarl.offboard.identification.canonical import canonical_weights
from cvarl.offboard.identification.criteria import (
    CRITERIA,
    information_criterion,
    parameter_count,
)
from cvarl.offboard.identification.flags import (
    DEFAULT_REFUSALS,
    DegenerateDataError,
    Flag,
    check_refuse,
    choice_flags,
    record_flags,
    scoring_fallback,
)
from cvarl.offboard.identification.model import CVAModel
from cvarl.offboard.identification.moments import Channels, LaggedMoments, lagged_moments
from cvarl.offboard.identification.rank import checked_cholesky, residual_logdet
from cvarl.offboard.identification.result import IdentificationResult, TableRow
from cvarl.offboard.identification.threads import BlasThreads, blas_threads_for, limited_blas
from cvarl.offboard.identification.windows import Record, check_record, window_mask
from cvarl.shared.errors import IdentificationError, SingularDataError

__all__ = [
    "DEFAULT_SCORING",
    "LAG_RULES",
    "SCORINGS",
    "VARIANTS",
    "IdentificationResult",
    "TableRow",
    "fit_cva",
    "identify",
]

logger = logging.getLogger(__name__)

VARIANTS = ("larimore", "plain")
LAG_RULES = ("aic", "paper")
SCORINGS = ("held_out", "in_sample", "out_of_fold")
#: The scoring of :func:`fit_cva` and :func:`identify` unless told otherwise.
DEFAULT_SCORING = "held_out"

#: Number of contiguous time blocks of ``scoring="out_of_fold"`` and ``"held_out"``.
_FOLDS = 5
#: Canonical correlations closer than this are tied (see ``_LagFit.orders``).
_TIE_TOL = 1e-9


@dataclass(frozen=True)
class _LagFit:
    """The canonical analysis of one lag, in scaled channel units (see ``Channels``).

    Attributes:
        l: Past horizon.
        k: Future horizon.
        J: Canonical weights on the scaled past vector, shape (r, r).
        correlations: Canonical correlations, descending.
        p_mean: Mean scaled past vector over the CVA windows, shape (r,).
        past_cov: Covariance of the scaled past vector over the CVA windows, shape (r, r).
        n_max: Largest order scored: the number of canonical variates, min(l(m+q), kq)
            unless the past's or the future's covariance is singular (then their ranks).
        n_bound: min(l(m+q), kq), the paper's bound on n.
        windows: Moments of the CVA windows the analysis was run on.
        window_rows: Their rows t.
    """

    l: int
    k: int
    J: NDArray[np.float64]
    correlations: NDArray[np.float64]
    p_mean: NDArray[np.float64]
    past_cov: NDArray[np.float64]
    n_max: int
    n_bound: int
    windows: LaggedMoments
    window_rows: NDArray[np.intp]

    @property
    def orders(self) -> tuple[int, ...]:
        """The orders scored: 1 .. n_max, except those that split a tie of correlations.

        Canonical variates with equal correlations (within ``_TIE_TOL``: in practice the
        correlations of exactly 1 of noiseless data) are unique only as a subspace; the
        SVD returns any rotation of them, and which one depends on the BLAS kernel. An
        order that takes part of such a block scores an arbitrary part, so it is not
        scored; orders at the block's edges are the same on every CPU.
        """
        s = self.correlations
        return tuple(
            n for n in range(1, self.n_max + 1) if n == s.size or s[n - 1] - s[n] > _TIE_TOL
        )


def _check_options(criterion: str, variant: str, scoring: str) -> None:
    if criterion not in CRITERIA:
        raise IdentificationError(f"criterion: expected one of {CRITERIA}, got {criterion!r}")
    if variant not in VARIANTS:
        raise IdentificationError(f"variant: expected one of {VARIANTS}, got {variant!r}")
    if scoring not in SCORINGS:
        raise IdentificationError(
            f"scoring: expected one of {SCORINGS}, got {scoring!r}; use 'held_out' (default) "
            f"for held-out residuals scored without AIC's penalty, 'in_sample' for the "
            f"paper's least-squares R or 'out_of_fold' for held-out residuals plus the penalty"
        )


def _windows_needed(record: Record, l: int, k: int) -> int:
    """Return the fewest usable windows that the canonical analysis of lag l, k accepts.

    Twice the number of covariance entries' worth of rows per stacked column, 2(2D + 1)
    for D = l(m+q) + k(q+m) columns: below it the past and future covariances are too
    poorly determined for their inverse square roots.
    """
    return 2 * (2 * (l * (record.m + record.q) + k * (record.q + record.m)) + 1)


def _window_rows(record: Record, l: int, k: int) -> NDArray[np.intp]:
    """Rows t whose window t-l .. t+k-1 is usable, checking there are enough of them."""
    if l < 1 or k < 1:
        raise IdentificationError(f"l and k: expected >= 1, got l={l}, k={k}")
    rows = np.flatnonzero(window_mask(record, -l, k - 1))
    need = _windows_needed(record, l, k)
    if rows.size < need:
        raise IdentificationError(
            f"too few usable windows for l={l}, k={k}: got {rows.size}, need at least {need} "
            f"(each window spans {l + k} consecutive visible rows of one episode, so one "
            f"episode needs {need + l + k - 1} rows); record more data or lower l and k"
        )
    return rows


def _analyse_lag(record: Record, channels: Channels, l: int, k: int, variant: str) -> _LagFit:
    """Run the canonical analysis for lag l and future horizon k on all usable windows."""
    rows = _window_rows(record, l, k)
    return _analyse_windows(lagged_moments(channels, rows, -l, k - 1), rows, l, k, variant)


def _analyse_windows(
    moments: LaggedMoments, rows: NDArray[np.intp], l: int, k: int, variant: str
) -> _LagFit:
    """Run the canonical analysis from the moments of the windows at ``rows``."""
    past = moments.past(l)
    future_inputs = moments.columns(range(k), True) if variant == "larimore" else None
    J, correlations = canonical_weights(
        moments.cov, moments.second, past, moments.columns(range(k), False), future_inputs
    )
    q = moments.d - moments.m
    return _LagFit(
        l=l,
        k=k,
        J=J,
        correlations=correlations,
        p_mean=moments.mean[past],
        past_cov=moments.cov[np.ix_(past, past)],
        n_max=int(correlations.size),
        n_bound=min(l * moments.d, k * q),
        windows=moments,
        window_rows=rows,
    )


def _regression_rows(record: Record, l: int) -> NDArray[np.intp]:
    """Rows t whose rows t-l .. t are all visible in one episode (p(t) and y(t) exist)."""
    return np.flatnonzero(window_mask(record, -l, 0))


def _selection(moments: LaggedMoments, columns: NDArray[np.intp]) -> NDArray[np.float64]:
    """Return the matrix that picks the given columns of h(t)."""
    M = np.zeros((columns.size, moments.cov.shape[0]))
    M[np.arange(columns.size), columns] = 1.0
    return M


def _order_moments(
    fit: _LagFit, moments: LaggedMoments
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the mean and covariance of x = [u(t); z_1..n_max(t); y(t)] over ``moments``.

    The canonical variates z = J p come from ``fit``; the rows of ``moments`` must have
    lags covering -l .. 0. Everything is in scaled channel units.
    """
    u_now, y_now = moments.columns([0], True), moments.columns([0], False)
    M = np.concatenate(
        [
            _selection(moments, u_now),
            fit.J[: fit.n_max] @ _selection(moments, moments.past(fit.l)),
            _selection(moments, y_now),
        ]
    )
    return moments.mapped(M, np.zeros(M.shape[0]))


def _check_scoring_rows(fit: _LagFit, moments: LaggedMoments, channels: Channels) -> None:
    m, q = channels.m, channels.d - channels.m
    if moments.n_rows <= 1 + m + fit.n_max + q:
        raise IdentificationError(
            f"too few samples to score orders up to {fit.n_max}: got {moments.n_rows}, need "
            f"more than {1 + m + fit.n_max + q}; record more data or lower l"
        )


def _regressor_names(fit: _LagFit, m: int) -> list[str]:
    """Names of the order search's regressors [u(t); z_1..n_max(t)], for messages."""
    return [f"u{i}(t)" for i in range(m)] + [f"z{i + 1}" for i in range(fit.n_max)]


def _logdets_in_units(sums: NDArray[np.float64], channels: Channels) -> NDArray[np.float64]:
    """Return log|R(n)| in the units of y from residual covariances in scaled units.

    An exact fit (:func:`~cvarl.offboard.identification.rank.is_exact`) is -inf.
    """
    log_units = 2.0 * float(np.log(channels.scale[channels.m :]).sum())
    return np.array([residual_logdet(R, log_units) for R in sums])


def _order_logdets(fit: _LagFit, moments: LaggedMoments, channels: Channels) -> NDArray[np.float64]:
    """Return log|R(n)| for n = 1 .. n_max, regressing y(t) on [1; u(t); z_1..n(t)].

    The regressions are fitted and scored on the rows of ``moments``, all from one
    covariance: with Cxx = L L^T over x = [u; z], b_i the rows of L^-1 Cxy, the residual
    covariance of order n is Cyy - sum_{i < m+n} b_i b_i^T, summed from the full
    regression outwards. R is in the units of y.
    """
    _check_scoring_rows(fit, moments, channels)
    m, q = channels.m, channels.d - channels.m
    _, C = _order_moments(fit, moments)
    p = m + fit.n_max
    L = checked_cholesky(C[:p, :p], f"order search at l={fit.l}", _regressor_names(fit, m))
    B = solve_triangular(L, C[:p, p:], lower=True)
    outer = B[:, :, None] * B[:, None, :]
    tails = np.cumsum(outer[::-1], axis=0)[::-1]  # tails[i] = sum over rows i.. of B
    full = C[p:, p:] - B.T @ B
    sums = full + np.concatenate([tails[m + 1 :], np.zeros((1, q, q))])
    return _logdets_in_units(sums, channels)


def _held_out_sums(
    fit: _LagFit, train: LaggedMoments, test: LaggedMoments, channels: Channels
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
    train_mean, train_C = _order_moments(fit, train)
    test_mean, test_C = _order_moments(fit, test)
    p = m + fit.n_max
    L = checked_cholesky(
        train_C[:p, :p], f"out-of-fold order search at l={fit.l}", _regressor_names(fit, m)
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


def _folds(record: Record, score_lag: int) -> Iterator[tuple[int, int, Record, NDArray[np.intp]]]:
    """Yield (start, stop, rest, test_rows) for each of the ``_FOLDS`` time blocks.

    ``rest`` is the record with rows start .. stop-1 marked not visible; ``test_rows`` are
    the block's rows with a full past of ``score_lag`` steps (possibly none).
    """
    scored = _regression_rows(record, score_lag)
    edges = np.linspace(0, record.u.shape[0], _FOLDS + 1).astype(np.intp)
    for start, stop in itertools.pairwise(edges):
        held_out = np.zeros(record.u.shape[0], dtype=bool)
        held_out[start:stop] = True
        rest = Record(
            u=record.u, y=record.y, episode=record.episode, visible=record.visible & ~held_out
        )
        yield int(start), int(stop), rest, scored[(scored >= start) & (scored < stop)]


@contextlib.contextmanager
def _in_fold(l: int, start: int, stop: int) -> Iterator[None]:
    """Name the fold in a :class:`SingularDataError` raised while fitting it."""
    try:
        yield
    except SingularDataError as err:
        raise SingularDataError(
            f"the fold fitted at l={l} with rows {start}..{stop - 1} held out: {err}"
        ) from err


def _out_of_fold_logdets(
    record: Record,
    channels: Channels,
    fit: _LagFit,
    scoring_moments: LaggedMoments,
    variant: str,
    score_lag: int,
) -> tuple[NDArray[np.float64], int]:
    """Return out-of-fold log|R(n)| for the lag of ``fit`` and the number of residuals pooled.

    The rows are cut into ``_FOLDS`` contiguous blocks in time. For each block the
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
    scored = _regression_rows(record, score_lag)
    edges = np.linspace(0, record.u.shape[0], _FOLDS + 1).astype(np.intp)
    need = _windows_needed(record, l, k)
    folds: list[tuple[_LagFit, LaggedMoments, LaggedMoments, tuple[int, int]]] = []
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
        with _in_fold(l, start, stop):
            fold = _analyse_windows(
                fit.windows.minus(lagged_moments(channels, cut, -l, k - 1)),
                rows[~touching],
                l,
                k,
                variant,
            )
        test = lagged_moments(channels, test_rows, -score_lag, 0)
        margin = scored[(scored >= stop) & (scored < stop + score_lag)]
        train = scoring_moments.minus(test).minus(lagged_moments(channels, margin, -score_lag, 0))
        _check_scoring_rows(fold, train, channels)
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
        with _in_fold(l, start, stop):
            total += _held_out_sums(dataclasses.replace(fold, n_max=n_max), train, test, channels)
    n_scored = sum(test.n_rows for _, _, test, _ in folds)
    return _logdets_in_units(total / n_scored, channels), n_scored


def _lag_shortfall(record: Record, l: int, k: int, scoring: str) -> str | None:
    """Return why the data cannot support lag l (future horizon k), or None if it can.

    Lag l is supported when the canonical analysis has enough windows and the orders up
    to min(l(m+q), kq) have more scoring rows (full past of l steps) than regressors; out
    of fold, every fold's fit on the other blocks must too. Every condition only gets
    harder as l grows (for k = l or k fixed), so the supported lags are 1 .. l_top.
    """
    m, q = record.m, record.q
    n_max = min(l * (m + q), k * q)
    regressors = 1 + m + n_max + q
    need = _windows_needed(record, l, k)
    fits = [("all rows", record, _regression_rows(record, l).size)]
    if scoring != "in_sample":
        fits = [
            (f"rows {start}..{stop - 1} held out", rest, _regression_rows(rest, l).size)
            for start, stop, rest, _ in _folds(record, l)
        ]
    for what, data, n_scoring in fits:
        windows = int(window_mask(data, -l, k - 1).sum())
        if windows < need:
            return (
                f"l={l}, k={k} needs {need} usable windows of {l + k} consecutive visible rows "
                f"in one episode (one episode of {need + l + k - 1} rows), got {windows} "
                f"({what})"
            )
        if n_scoring <= regressors:
            return (
                f"l={l} scores orders up to {n_max} and needs more than {regressors} rows "
                f"with a full past of {l} steps, got {n_scoring} ({what})"
            )
    return None


def _supported_lag(record: Record, l_max: int, k: int | None, scoring: str) -> tuple[int, str]:
    """Return the largest l <= l_max the data supports (0 if none) and why l + 1 is not.

    The reason is empty when l_max itself is supported.
    """
    for l in range(1, l_max + 1):
        shortfall = _lag_shortfall(record, l, l if k is None else k, scoring)
        if shortfall is not None:
            return l - 1, shortfall
    return l_max, ""


def _criterion_values(
    fit: _LagFit,
    logdets: NDArray[np.float64],
    criterion: str,
    n_samples: int,
    m: int,
    q: int,
    scoring: str,
) -> dict[int, float]:
    """Return the criterion for the orders ``fit.orders``, given log|R(n)| from ``scoring``.

    With ``held_out`` scoring, AIC's 2 lambda(n) is taken off every criterion: the
    held-out residuals already pay for the fitted parameters (AIC's penalty is the
    in-sample estimate of exactly that cost; Stone 1977: cross-validation and AIC agree
    asymptotically), so AIC becomes N log|R_held_out| and AICc and BIC keep only what
    they add to AIC.
    """
    values = {}
    for n, ld in enumerate(logdets, start=1):
        if n not in fit.orders and n != len(logdets):  # the largest order scored stays
            continue
        n_params = parameter_count(n, m, q)
        value = information_criterion(criterion, n_samples, float(ld), n_params)
        values[n] = value - 2.0 * n_params if scoring == "held_out" else value
    return values


def _build_model(
    fit: _LagFit,
    moments: LaggedMoments,
    channels: Channels,
    n: int,
    criterion: str,
    variant: str,
    aic: dict[int, float],
) -> CVAModel:
    """Whiten the first n canonical variates and fit the state-space matrices.

    The least squares for [mu(t+1); y(t)] on [1; mu(t); u(t)] is solved from the moments
    of the regression rows (lags -l .. 0: p(t+1) lies inside them), in the units of u, y.
    """
    m, q, l = channels.m, channels.d - channels.m, fit.l
    if not 1 <= n <= fit.n_max:
        lowered = (
            f", lowered to {fit.n_max}: the number of canonical variates, as the covariance "
            f"of the past or of the future is singular (exactly dependent data)"
            if fit.n_max < fit.n_bound
            else ""
        )
        raise IdentificationError(
            f"n={n}: expected 1 <= n <= min(l(m+q), kq) = {fit.n_bound} for l={l}, "
            f"k={fit.k}{lowered}"
        )
    J_n = fit.J[:n]
    # Lower-triangular whitening keeps the canonical order (a Gram-Schmidt of the variates)
    # and makes E{mu mu^T} = I_n on the fitting windows; for plain CCA it is the identity.
    U_s = solve_triangular(
        checked_cholesky(J_n @ fit.past_cov @ J_n.T, f"state whitening at l={l}, n={n}"),
        J_n,
        lower=True,
    )
    u_now, y_now = moments.columns([0], True), moments.columns([0], False)
    mu_offset = -U_s @ fit.p_mean
    M = np.concatenate(
        [
            U_s @ _selection(moments, moments.past(l)),
            channels.scale[:m, None] * _selection(moments, u_now),
            U_s @ _selection(moments, moments.past(l, shift=1)),
            channels.scale[m:, None] * _selection(moments, y_now),
        ]
    )
    offset = np.concatenate([mu_offset, channels.offset[:m], mu_offset, channels.offset[m:]])
    mean, C = moments.mapped(M, offset)
    p = n + m
    L = checked_cholesky(C[:p, :p], f"model fit at l={l}, n={n}")
    B = solve_triangular(L, C[:p, p:], lower=True)
    coef = solve_triangular(L.T, B, lower=False).T  # rows: targets [mu(t+1); y(t)]
    intercept = mean[p:] - coef @ mean[:p]
    R = C[p + n :, p + n :] - B[:, n:].T @ B[:, n:]
    past_channels = moments.past(l) % channels.d
    return CVAModel(
        l=l,
        k=fit.k,
        n=n,
        m=m,
        q=q,
        U_n=U_s / channels.scale[past_channels],
        p_mean=fit.p_mean * channels.scale[past_channels] + channels.offset[past_channels],
        A=coef[:n, :n],
        B=coef[:n, n:],
        C=coef[n:, :n],
        D=coef[n:, n:],
        c_mu=intercept[:n],
        c_y=intercept[n:],
        R=R,
        logdet_R=residual_logdet(
            R / np.outer(channels.scale[m:], channels.scale[m:]),
            2.0 * float(np.log(channels.scale[m:]).sum()),
        ),
        aic=aic,
        criterion=criterion,
        canonical_correlations=fit.correlations,
        variant=variant,
        n_samples=moments.n_rows,
    )


def _scored_logdets(
    record: Record,
    channels: Channels,
    fit: _LagFit,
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
        return _order_logdets(fit, moments, channels), moments.n_rows
    return _out_of_fold_logdets(record, channels, fit, moments, variant, score_lag)


def _fit_lag(
    record: Record,
    channels: Channels,
    fit: _LagFit,
    n: int | None,
    criterion: str,
    variant: str,
    scoring: str,
) -> CVAModel:
    """Score every order of one lag on its regression rows and build the chosen model."""
    moments = lagged_moments(channels, _regression_rows(record, fit.l), -fit.l, 0)
    logdets, n_scored = _scored_logdets(record, channels, fit, moments, fit.l, variant, scoring)
    values = _criterion_values(fit, logdets, criterion, n_scored, record.m, record.q, scoring)
    chosen = min(values, key=values.__getitem__) if n is None else n
    return _build_model(fit, moments, channels, chosen, criterion, variant, values)


def fit_cva(
    u: NDArray[np.floating],
    y: NDArray[np.floating],
    l: int = 2,
    k: int | None = None,
    n: int | None = None,
    criterion: str = "aic",
    episode: NDArray[np.integer] | None = None,
    *,
    variant: str = "larimore",
    scoring: str = DEFAULT_SCORING,
    blas_threads: BlasThreads = "auto",
) -> CVAModel:
    """Identify a local predictive model of one object by canonical variate analysis.

    Args:
        u: Inputs, shape (N, m): motor commands, e.g. v, phi in {-1, 0, 1}.
        y: Outputs, shape (N, q): image features in px; an all-NaN row marks "not visible".
        l: Past horizon in samples (l >= 1).
        k: Future horizon in samples; defaults to l.
        n: State dimension; None chooses it by ``criterion`` over
            1 <= n <= min(l(m+q), kq).
        criterion: ``aic`` (the paper's, default), ``aicc`` or ``bic``.
        episode: Optional episode ids, shape (N,); no window spans two episodes.
        variant: ``larimore`` (default) removes the future inputs' effect from past and
            future before the canonical analysis, as Larimore's CVA does; robots hold
            actions over several frames, so past and future inputs correlate and plain
            CCA takes that correlation for state and overestimates n. ``plain`` is the
            paper's literal CCA of past and future.
        scoring: How the residual covariance R(n) that the criterion scores is taken.
            ``held_out`` (default) cuts the rows into 5 contiguous time blocks and, for
            each, fits both the canonical analysis and the regression on the other
            blocks (dropping windows that touch the held-out block) and takes the
            one-step residuals of y on the held-out block; R(n) is the covariance of the
            pooled held-out residuals, and the criterion drops AIC's 2 lambda(n) (the
            held-out residuals already pay for the fitted parameters): AIC(n) =
            N log|R_held_out(n)|. ``out_of_fold`` is the same R(n) with the full
            criterion (the penalty counted twice: it under-selects). ``in_sample`` is
            the paper's least-squares residual covariance on the fitting rows; it
            favours extra variates, each chosen to correlate with the y(t) it is then
            scored on, so AIC picks n one or two too high on low-order systems. On the
            270 validation systems of bench/identify_recovery.py (orders 1-8, q 2-8,
            N 500-10 000, SNR 2-100) exact recovery was 0.79 held out, 0.75 out of
            fold, 0.68 in sample (docs/results/identification_benchmark.md). Held-out
            scoring costs about 3x the in-sample time (each fold's moments are the
            all-rows moments minus the dropped rows'). Only the choice of n changes:
            the model returned is fitted on all data.
        blas_threads: ``"auto"`` (default) runs BLAS on the thread count that is fastest
            for the problem's size (one thread up to far beyond N = 1e5, see
            :mod:`~cvarl.offboard.identification.threads`), None leaves BLAS as
            configured, an int sets that many threads. The model agrees to rounding.

    Returns:
        The identified :class:`CVAModel`; ``model.aic`` holds the criterion for every n,
        scored on all rows with a full past (held out unless ``scoring="in_sample"``),
        except an n that splits a block of equal canonical correlations (exact data;
        see :func:`identify`). Its ``logdet_R`` is -inf when y is predicted exactly.
        ``fit_cva`` refuses nothing for being degenerate: :func:`identify` does.

    Raises:
        IdentificationError: On malformed data, too few usable windows, constant inputs
            or outputs, or an unknown option.

    References:
        Larimore (1990), "Canonical variate analysis in identification, filtering, and
        adaptive control"; Van Overschee & De Moor (1996), §3.3; Uchibe et al. (1998).
    """
    _check_options(criterion, variant, scoring)
    record = check_record(u, y, episode)
    k = l if k is None else k
    limit = blas_threads_for(blas_threads, record.u.shape[0], (l + k) * (record.m + record.q))
    with limited_blas(limit):
        channels = Channels.of(record)
        fit = _analyse_lag(record, channels, l, k, variant)
        return _fit_lag(record, channels, fit, n, criterion, variant, scoring)


def identify(
    u: NDArray[np.floating],
    y: NDArray[np.floating],
    l_max: int = 8,
    criterion: str = "aic",
    episode: NDArray[np.integer] | None = None,
    *,
    lag_rule: str = "aic",
    variant: str = "larimore",
    k: int | None = None,
    scoring: str = DEFAULT_SCORING,
    blas_threads: BlasThreads = "auto",
    refuse: tuple[str, ...] = DEFAULT_REFUSALS,
    n_deployed_max: int | None = None,
) -> IdentificationResult:
    """Choose the lag l and order n of a CVA model by the paper's §2.3 procedure.

    For l = 1, 2, ...: identify, take n*(l) = argmin criterion(n); stop when the
    criterion at n*(l) is not lower than at l-1 (choose l-1), at ``l_max``, or at the
    largest lag the data supports, whichever comes first. With ``lag_rule="paper"`` also
    stop as soon as log|R(n*)| < 0 (choose that l).

    The largest supported lag l_top counts every episode's windows: lag l needs enough
    windows of l + k consecutive visible rows for the canonical analysis and more rows
    with a full past of l steps than the order regressions have regressors (out of fold:
    in every fold's fitting data). When l_top < l_max the search runs over 1 .. l_top
    (scored on the rows with a full past of l_top steps), logs a warning, and says so in
    the last table row's ``note`` and in ``stop_reason``.

    Args:
        u: Inputs, shape (N, m).
        y: Outputs, shape (N, q); all-NaN rows mark "not visible".
        l_max: Largest lag tried (the data may support fewer).
        criterion: ``aic``, ``aicc`` or ``bic``.
        episode: Optional episode ids, shape (N,).
        lag_rule: ``aic`` (default, unit-free) or ``paper`` (adds the log|R| < 0 stop).
        variant: ``larimore`` (default) or ``plain``; see :func:`fit_cva`.
        k: Future horizon for every l; defaults to k = l.
        scoring: ``held_out`` (default), ``in_sample`` (the paper's least-squares R)
            or ``out_of_fold``; see :func:`fit_cva`. The same scoring chooses n at every
            lag and compares the lags, on the common samples; the chosen model is
            refitted on all data either way. When held-out or out-of-fold scoring is
            singular (``SingularDataError``: a fold's fitting rows leave an input or
            feature without variance, as an object seen there only under one held
            action does) the whole search is run again in sample, and the result carries
            a ``scoring_fallback`` flag and ``scoring="in_sample"``; add
            ``scoring_fallback`` to ``refuse`` to refuse such data instead.
        blas_threads: ``"auto"`` (default), None or a thread count; see :func:`fit_cva`.
        refuse: The flag kinds that refuse the data (default ``exact_fit``,
            ``repeated_frames``, ``dependent_features``); any of
            :data:`~cvarl.offboard.identification.flags.KINDS`, e.g. add
            ``one_episode`` to refuse a single episode, or pass ``()`` to only flag.
        n_deployed_max: The largest order to deploy, or None (default) for no cap. When
            the chosen n exceeds it, the result's ``capped_model`` is the chosen lag's
            model refitted at n = ``n_deployed_max`` (its leading canonical states) and
            ``result.deployed`` returns it; ``result.model`` stays the criterion's choice.

    The result's ``flags`` say what was found about the data and the choice
    (:mod:`~cvarl.offboard.identification.flags`), and each is logged as a warning: a
    minimum at the largest order or lag searched (``order_at_boundary``,
    ``lag_at_boundary``), a single episode (``one_episode``, with ``episode`` given), a
    fall back to in-sample scoring (``scoring_fallback``), and the refusals below.

    Returns:
        The chosen model, the table of every (l, n) tried, why the search stopped, and
        the flags.

    Raises:
        DegenerateDataError: (an IdentificationError) When a finding of a kind in
            ``refuse`` is made; by default when the chosen model predicts y exactly
            (log|R| = -inf: noiseless or constructed data), the frames repeat (a looped
            camera folder) or a feature is a linear combination of the others. Its
            ``flags`` give the reasons and its ``result`` the identification as far as
            it went (None when the search could not run on the data).
        IdentificationError: On malformed data, an unknown option, or when not even
            l = 1 fits (the message names how many rows that needs).
        SingularDataError: (an IdentificationError) When the data is singular in sample
            too (an input or feature without variance over all rows).
    """
    _check_options(criterion, variant, scoring)
    if lag_rule not in LAG_RULES:
        raise IdentificationError(f"lag_rule: expected one of {LAG_RULES}, got {lag_rule!r}")
    if l_max < 1:
        raise IdentificationError(f"l_max: expected >= 1, got {l_max}")
    if n_deployed_max is not None and (
        not isinstance(n_deployed_max, int | np.integer) or n_deployed_max < 1
    ):
        raise IdentificationError(
            f"n_deployed_max: expected None or an int >= 1, got {n_deployed_max!r}"
        )
    refuse = check_refuse(refuse)
    record = check_record(u, y, episode)
    found = tuple(
        dataclasses.replace(flag, refuses=flag.kind in refuse)
        for flag in record_flags(record, episodes_given=episode is not None)
    )
    refusing = tuple(flag for flag in found if flag.refuses)
    search = _Search(record, l_max, k, criterion, lag_rule, variant, blas_threads, n_deployed_max)
    try:
        result = search.falling_back(scoring)
    except IdentificationError as err:
        if not refusing:
            raise
        raise DegenerateDataError(
            _refusal_message(refusing) + f" (the search failed too: {err})", flags=refusing
        ) from err
    chosen = tuple(dataclasses.replace(f, refuses=f.kind in refuse) for f in result.flags)
    result = dataclasses.replace(result, flags=found + chosen)
    logger.info(
        "identify: chose l=%d, n=%d; lag search stopped at l=%d: %s",
        result.model.l,
        result.model.n,
        result.table[-1].l,
        result.stop_reason,
    )
    for flag in result.flags:
        logger.warning("identify: %s", flag)
    if result.refusals:
        raise DegenerateDataError(
            _refusal_message(result.refusals), flags=result.refusals, result=result
        )
    return result


def _refusal_message(refusing: tuple[Flag, ...]) -> str:
    reasons = "; ".join(f"{flag.kind}: {flag.message}" for flag in refusing)
    return f"identify refused the data, no model should be deployed from it: {reasons}"


@dataclass(frozen=True)
class _Search:
    """The lag search of :func:`identify` on one record, with every option but the scoring."""

    record: Record
    l_max: int
    k: int | None
    criterion: str
    lag_rule: str
    variant: str
    blas_threads: BlasThreads
    n_deployed_max: int | None

    def falling_back(self, scoring: str) -> IdentificationResult:
        """Run the search scored by ``scoring``, in sample if a fold of it is singular.

        Raises:
            SingularDataError: When the in-sample search is singular too (the error of
                the held-out one is its cause).
            IdentificationError: When the data supports no lag under ``scoring``.
        """
        try:
            return self.run(scoring)
        except SingularDataError as err:
            if scoring == "in_sample":
                raise
            flag = scoring_fallback(scoring, err)
            try:
                result = self.run("in_sample")
            except IdentificationError as in_sample:
                raise in_sample from err
        return dataclasses.replace(result, flags=(flag, *result.flags))

    def run(self, scoring: str) -> IdentificationResult:
        """Find the largest lag the data supports under ``scoring`` and search up to it."""
        record, l_max = self.record, self.l_max
        n_rows = record.u.shape[0]
        l_top, shortfall = _supported_lag(record, l_max, self.k, scoring)
        if l_top == 0:
            raise IdentificationError(
                f"identify: not even l = 1 fits the data ({n_rows} rows, "
                f"{int(record.visible.sum())} visible, {np.unique(record.episode).size} "
                f"episode(s), scoring={scoring!r}): {shortfall}; record more data"
            )
        if l_top < l_max:
            logger.warning(
                "identify: l_max=%d lowered to l=%d, the largest lag the data supports "
                "(%d rows): %s",
                l_max,
                l_top,
                n_rows,
                shortfall,
            )
        k_top = l_top if self.k is None else self.k
        threads = blas_threads_for(
            self.blas_threads, n_rows, (l_top + k_top) * (record.m + record.q)
        )
        with limited_blas(threads):
            return _search(
                record,
                l_max,
                l_top,
                shortfall,
                self.k,
                self.criterion,
                self.lag_rule,
                self.variant,
                scoring,
                self.n_deployed_max,
            )


def _search(
    record: Record,
    l_max: int,
    l_top: int,
    shortfall: str,
    k: int | None,
    criterion: str,
    lag_rule: str,
    variant: str,
    scoring: str,
    n_deployed_max: int | None,
) -> IdentificationResult:
    """Run the lag search over l = 1 .. l_top on the rows with a full past of l_top.

    When the chosen n exceeds ``n_deployed_max``, the chosen lag's model is also fitted
    at n = ``n_deployed_max`` (the result's ``capped_model``).
    """
    channels = Channels.of(record)
    common = lagged_moments(channels, _regression_rows(record, l_top), -l_top, 0)
    table: list[TableRow] = []
    fits: dict[int, _LagFit] = {}
    best: tuple[float, int, int] | None = None
    stop = ""
    exhausted = False
    tied: list[tuple[int, int]] = []
    for l in range(1, l_top + 1):
        try:
            fit = _analyse_lag(record, channels, l, l if k is None else k, variant)
            logdets, n_scored = _scored_logdets(
                record, channels, fit, common, l_top, variant, scoring
            )
        except SingularDataError as err:
            if l == 1:
                raise
            l_top, shortfall = l - 1, f"at l={l}, {err}"
            logger.warning("identify: the lag search stops at l=%d: %s", l_top, shortfall)
            exhausted = True
            break
        fits[l] = fit
        values = _criterion_values(
            fits[l], logdets, criterion, n_scored, record.m, record.q, scoring
        )
        table.extend(TableRow(l, n, float(logdets[n - 1]), values[n]) for n in values)
        tied.extend((l, n) for n in range(1, len(logdets) + 1) if n not in values)
        n_star = min(values, key=values.__getitem__)
        if best is not None and values[n_star] >= best[0]:
            stop = f"{criterion.upper()} did not fall from l={l - 1}, so l={l - 1} is chosen"
            break
        best = (values[n_star], l, n_star)
        if lag_rule == "paper" and logdets[n_star - 1] < 0:
            stop = f"log|R| < 0 at l={l} (lag_rule='paper')"
            break
    else:
        exhausted = True
    if exhausted:
        stop = (
            f"reached l_max={l_max}"
            if l_top == l_max
            else f"l_max={l_max} asked, but the data supports l <= {l_top}: {shortfall}"
        )
    table[-1] = TableRow(table[-1].l, table[-1].n, table[-1].logdet_R, table[-1].aic, stop)
    assert best is not None  # the loop runs at least once: l_top >= 1
    _, l_star, n_star = best
    model = _fit_lag(record, channels, fits[l_star], n_star, criterion, variant, scoring)
    capped = None
    if n_deployed_max is not None and model.n > n_deployed_max:
        moments = lagged_moments(channels, _regression_rows(record, l_star), -l_star, 0)
        capped = _build_model(
            fits[l_star], moments, channels, n_deployed_max, criterion, variant, dict(model.aic)
        )
        logger.info(
            "identify: n=%d capped to n_deployed_max=%d at l=%d", model.n, n_deployed_max, l_star
        )
    longest = max(fits.values(), key=lambda f: f.n_bound)
    flags = choice_flags(
        model,
        next(r.logdet_R for r in table if (r.l, r.n) == (model.l, model.n)),
        (longest.l, longest.k, longest.n_bound),
        criterion=criterion,
        l_max=l_max,
        l_top=l_top,
        shortfall=shortfall,
        exhausted=exhausted,
    )
    return IdentificationResult(
        model=model,
        table=tuple(table),
        n_samples=common.n_rows,
        criterion=criterion,
        lag_rule=lag_rule,
        l_supported=l_top,
        stop_reason=stop,
        scoring=scoring,
        flags=flags,
        tied=tuple(tied),
        capped_model=capped,
    )
