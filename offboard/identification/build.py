"""Building the model of one lag: the chosen order's state-space fit.

:func:`build_model` whitens the first n canonical variates of a
:class:`~cvarl.offboard.identification.lagfit.LagFit` into the state mu(t) and fits
[mu(t+1); y(t)] on [1; mu(t); u(t)] by least squares from the moments of the regression
rows, giving a :class:`~cvarl.offboard.identification.model.CVAModel` in the units of u
and y. :func:`fit_lag` scores every order of the lag first and builds the one the
criterion chooses (or the n asked for).

Names: U_s the whitening of the variates in scaled units, A, B, C, D the state-space
matrices, c_mu and c_y their intercepts, R the residual covariance of y.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from cvarl.offboard.identification.folds import scored_logdets, scoring_rows
from cvarl.offboard.identification.lagfit import LagFit
from cvarl.offboard.identification.model import CVAModel
from cvarl.offboard.identification.moments import Channels, LaggedMoments
from cvarl.offboard.identification.orders import criterion_values, selection
from cvarl.offboard.identification.rank import checked_cholesky, residual_logdet
from cvarl.offboard.identification.windows import Record
from cvarl.shared.errors import IdentificationError

__all__ = ["build_model", "fit_lag"]


def build_model(
    fit: LagFit,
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
            U_s @ selection(moments, moments.past(l)),
            channels.scale[:m, None] * selection(moments, u_now),
            U_s @ selection(moments, moments.past(l, shift=1)),
            channels.scale[m:, None] * selection(moments, y_now),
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


def fit_lag(
    record: Record,
    channels: Channels,
    fit: LagFit,
    n: int | None,
    criterion: str,
    variant: str,
    scoring: str,
) -> CVAModel:
    """Score every order of one lag on its regression rows and build the chosen model."""
    rows = scoring_rows(record, channels, fit.l, scoring, fit)
    logdets, n_scored = scored_logdets(record, channels, fit, rows, variant, scoring)
    values = criterion_values(fit, logdets, criterion, n_scored, record.m, record.q, scoring)
    chosen = min(values, key=values.__getitem__) if n is None else n
    return build_model(fit, rows.moments, channels, chosen, criterion, variant, values)
