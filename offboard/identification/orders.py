"""In-sample order scores of one lag: log|R(n)| for every n, and the criterion on them.

The order search regresses y(t) on x(t) = [1; u(t); z_1..n(t)], z = J p(t) the canonical
variates of a :class:`~cvarl.offboard.identification.lagfit.LagFit`, for n = 1 .. n_max.
The regressions on prefixes of the variates are nested, so all of them come from one
covariance and one Cholesky factor (:func:`order_logdets`); :func:`order_moments` maps
the moments of the stacked windows onto [u; z; y]. :func:`criterion_values` turns the
log|R(n)| of any scoring into the information criterion of each order that may be chosen.

Names: m inputs, q outputs, R(n) the residual covariance of order n in the units of y.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from cvarl.offboard.identification.criteria import information_criterion, parameter_count
from cvarl.offboard.identification.lagfit import LagFit
from cvarl.offboard.identification.moments import Channels, LaggedMoments
from cvarl.offboard.identification.rank import checked_cholesky, residual_logdets
from cvarl.shared.errors import IdentificationError

__all__ = [
    "check_scoring_rows",
    "criterion_values",
    "logdets_in_units",
    "order_logdets",
    "order_moments",
    "regressor_names",
    "selection",
]


def selection(moments: LaggedMoments, columns: NDArray[np.intp]) -> NDArray[np.float64]:
    """Return the matrix that picks the given columns of h(t)."""
    M = np.zeros((columns.size, moments.cov.shape[0]))
    M[np.arange(columns.size), columns] = 1.0
    return M


def order_moments(
    fit: LagFit, moments: LaggedMoments
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the mean and covariance of x = [u(t); z_1..n_max(t); y(t)] over ``moments``.

    The canonical variates z = J p come from ``fit``; the rows of ``moments`` must have
    lags covering -l .. 0. Everything is in scaled channel units.
    """
    u_now, y_now = moments.columns([0], True), moments.columns([0], False)
    M = np.concatenate(
        [
            selection(moments, u_now),
            fit.J[: fit.n_max] @ selection(moments, moments.past(fit.l)),
            selection(moments, y_now),
        ]
    )
    return moments.mapped(M, np.zeros(M.shape[0]))


def check_scoring_rows(fit: LagFit, moments: LaggedMoments, channels: Channels) -> None:
    """Refuse scoring rows too few for the regressions of every order up to ``fit.n_max``.

    Raises:
        IdentificationError: When there are no more rows than the 1 + m + n_max + q
            columns of the full regression.
    """
    m, q = channels.m, channels.d - channels.m
    if moments.n_rows <= 1 + m + fit.n_max + q:
        raise IdentificationError(
            f"too few samples to score orders up to {fit.n_max}: got {moments.n_rows}, need "
            f"more than {1 + m + fit.n_max + q}; record more data or lower l"
        )


def regressor_names(fit: LagFit, m: int) -> list[str]:
    """Names of the order search's regressors [u(t); z_1..n_max(t)], for messages."""
    return [f"u{i}(t)" for i in range(m)] + [f"z{i + 1}" for i in range(fit.n_max)]


def logdets_in_units(sums: NDArray[np.float64], channels: Channels) -> NDArray[np.float64]:
    """Return log|R(n)| in the units of y from residual covariances in scaled units.

    An exact fit (:func:`~cvarl.offboard.identification.rank.is_exact`) is -inf.
    """
    log_units = 2.0 * float(np.log(channels.scale[channels.m :]).sum())
    return residual_logdets(np.ascontiguousarray(sums), log_units)


def order_logdets(fit: LagFit, moments: LaggedMoments, channels: Channels) -> NDArray[np.float64]:
    """Return log|R(n)| for n = 1 .. n_max, regressing y(t) on [1; u(t); z_1..n(t)].

    The regressions are fitted and scored on the rows of ``moments``, all from one
    covariance: with Cxx = L L^T over x = [u; z], b_i the rows of L^-1 Cxy, the residual
    covariance of order n is Cyy - sum_{i < m+n} b_i b_i^T, summed from the full
    regression outwards. R is in the units of y.
    """
    check_scoring_rows(fit, moments, channels)
    m, q = channels.m, channels.d - channels.m
    _, C = order_moments(fit, moments)
    p = m + fit.n_max
    L = checked_cholesky(C[:p, :p], f"order search at l={fit.l}", regressor_names(fit, m))
    B = solve_triangular(L, C[:p, p:], lower=True)
    outer = B[:, :, None] * B[:, None, :]
    tails = np.cumsum(outer[::-1], axis=0)[::-1]  # tails[i] = sum over rows i.. of B
    full = C[p:, p:] - B.T @ B
    sums = full + np.concatenate([tails[m + 1 :], np.zeros((1, q, q))])
    return logdets_in_units(sums, channels)


def criterion_values(
    fit: LagFit,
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
    orders = set(fit.orders)
    for n, ld in enumerate(logdets, start=1):
        if n not in orders and n != len(logdets):  # the largest order scored stays
            continue
        n_params = parameter_count(n, m, q)
        value = information_criterion(criterion, n_samples, float(ld), n_params)
        values[n] = value - 2.0 * n_params if scoring == "held_out" else value
    return values
