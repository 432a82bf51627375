"""Every lag's order scores on common samples, for comparing order and lag rules offline.

:func:`identify` stops its lag search at the first lag whose best criterion does not
fall (or at ``l_max``), and scores one criterion. :func:`scan_lags` runs the same
canonical analyses and the same scoring (``held_out`` or ``in_sample``) over every lag
1 .. l_top without stopping, and returns the raw material of any order rule: for every
lag, log|R(n)| for n = 1 .. n_max on the rows with a full past of l_top steps (so lags
compare), the number of residuals behind it, the orders a rule may pick (those that do
not split a tie of canonical correlations) and the canonical correlations themselves
(for singular-value criteria). ``bench/identify_criteria.py`` compares rules on it.

The scores are those :func:`identify` computes: the held-out ``scan.lags[l-1].logdets``
are the ``logdet_R`` of identify's table rows at that lag (tested), so a rule re-scored
here picks what identify would pick with that rule.

Example:
    >>> scan = scan_lags(u, y, l_max=15, scoring="held_out")  # doctest: +SKIP
    >>> [lag.logdets.argmin() + 1 for lag in scan.lags]  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.identification.folds import fold_edges, scored_logdets, scoring_rows
from cvarl.offboard.identification.lagfit import analyse_lag
from cvarl.offboard.identification.moments import Channels
from cvarl.offboard.identification.support import supported_lag
from cvarl.offboard.identification.threads import BlasThreads, blas_threads_for, limited_blas
from cvarl.offboard.identification.windows import check_record
from cvarl.shared.errors import IdentificationError, SingularDataError

__all__ = ["LagScan", "LagScore", "scan_lags"]

#: The scorings :func:`scan_lags` takes (out of fold is held out plus AIC's penalty).
SCAN_SCORINGS = ("held_out", "in_sample")


@dataclass(frozen=True)
class LagScore:
    """The order scores of one lag.

    Attributes:
        l: Past horizon.
        k: Future horizon.
        logdets: log|R(n)| for n = 1 .. n_max, in the units of y; -inf for an exact fit.
        n_scored: Number of residuals R was estimated from (the common rows in sample,
            the pooled held-out rows held out).
        orders: The orders a rule may choose: those not splitting a tie of canonical
            correlations, and n_max (as :func:`identify` keeps them).
        correlations: Canonical correlations of the lag, descending.
        n_windows: Number of CVA windows the correlations came from.
    """

    l: int
    k: int
    logdets: NDArray[np.float64]
    n_scored: int
    orders: tuple[int, ...]
    correlations: NDArray[np.float64]
    n_windows: int


@dataclass(frozen=True)
class LagScan:
    """Every lag's scores on one record.

    Attributes:
        lags: One :class:`LagScore` per lag 1 .. l_top, in order.
        l_top: The largest lag scanned: the largest <= l_max the data supports, or the
            lag below the first whose windows were singular.
        m: Number of inputs.
        q: Number of outputs.
        scoring: ``held_out`` or ``in_sample``.
    """

    lags: tuple[LagScore, ...]
    l_top: int
    m: int
    q: int
    scoring: str


def scan_lags(
    u: NDArray[np.floating],
    y: NDArray[np.floating],
    l_max: int = 8,
    episode: NDArray[np.integer] | None = None,
    *,
    k: int | None = None,
    variant: str = "larimore",
    scoring: str = "held_out",
    blas_threads: BlasThreads = "auto",
) -> LagScan:
    """Score every order of every lag 1 .. l_top on the rows with a full past of l_top.

    Args:
        u: Inputs, shape (N, m).
        y: Outputs, shape (N, q); all-NaN rows mark "not visible".
        l_max: Largest lag scanned (the data may support fewer, as in :func:`identify`).
        episode: Optional episode ids, shape (N,).
        k: Future horizon for every l; defaults to k = l.
        variant: ``larimore`` (default) or ``plain``; see :func:`fit_cva`.
        scoring: ``held_out`` (default) or ``in_sample``.
        blas_threads: ``"auto"`` (default), None or a thread count; see :func:`fit_cva`.

    Returns:
        The scan.

    Raises:
        IdentificationError: On malformed data, an unknown scoring, or when not even
            l = 1 fits.
        SingularDataError: When lag 1 is singular (no fallback here, unlike identify).
    """
    if scoring not in SCAN_SCORINGS:
        raise IdentificationError(
            f"scoring: expected one of {SCAN_SCORINGS}, got {scoring!r}; out of fold is "
            f"held_out scores plus AIC's penalty, which a rule adds itself"
        )
    if l_max < 1:
        raise IdentificationError(f"l_max: expected >= 1, got {l_max}")
    record = check_record(u, y, episode)
    l_top, shortfall = supported_lag(record, l_max, k, scoring)
    if l_top == 0:
        raise IdentificationError(f"scan_lags: not even l = 1 fits the data: {shortfall}")
    k_top = l_top if k is None else k
    limit = blas_threads_for(
        blas_threads, record.u.shape[0], (l_top + k_top) * (record.m + record.q)
    )
    with limited_blas(limit):
        channels = Channels.of(record)
        rows = scoring_rows(record, channels, l_top, scoring)
        edges = None if scoring == "in_sample" else fold_edges(record)
        lags: list[LagScore] = []
        for l in range(1, l_top + 1):
            try:
                fit = analyse_lag(record, channels, l, l if k is None else k, variant, edges)
                logdets, n_scored = scored_logdets(record, channels, fit, rows, variant, scoring)
            except SingularDataError:
                if l == 1:
                    raise
                break
            orders = tuple(n for n in fit.orders if n <= logdets.size)
            if logdets.size not in orders:
                orders = (*orders, int(logdets.size))
            lags.append(
                LagScore(
                    l=l,
                    k=fit.k,
                    logdets=logdets,
                    n_scored=n_scored,
                    orders=orders,
                    correlations=fit.correlations,
                    n_windows=int(fit.window_rows.size),
                )
            )
    return LagScan(lags=tuple(lags), l_top=len(lags), m=record.m, q=record.q, scoring=scoring)
