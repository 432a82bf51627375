"""Rank decisions of CVA with explicit, scale-aware tolerances.

Every "is this matrix singular?" that identification asks is answered here, on a matrix
scaled to unit diagonal (a correlation matrix, or a covariance of unit-variance channels),
against a fixed relative tolerance. Before, the answer was whatever the Cholesky factor of
a nearly singular matrix did with the BLAS kernel's rounding: on a noiseless trajectory
the same data identified on one CPU and failed "the regressors are linearly dependent" on
another. Rounding leaves eigenvalues of a unit-diagonal matrix near 1e-16 .. 1e-13; the
tolerances below sit three orders above that and far below any measured noise (an
eigenvalue of 1e-10 is a direction whose standard deviation is 1e-5 of the channels'), so
exactly dependent data (noiseless, repeated or constructed) falls on one side and measured
data on the other, on every CPU.

- :data:`RANK_TOL`: an eigenvalue of a unit-diagonal covariance at most this times the
  largest spans no direction: :func:`range_inverse_sqrt` drops it (the canonical analysis
  then works in the numerical range of the past and of the future), and
  :func:`checked_cholesky` refuses regressors that have one.
- :data:`EXACT_TOL`: a residual covariance of unit-variance outputs with an eigenvalue at
  most this is an exact fit: some combination of the features is predicted without error,
  and log|R| is -inf (:func:`residual_logdet`), not a rounding-level number such as -59
  whose value, and the AIC comparisons made on it, depend on the CPU.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dtrtri

from cvarl.shared.errors import SingularDataError

__all__ = [
    "EXACT_TOL",
    "RANK_TOL",
    "checked_cholesky",
    "full_range_inverse_factor",
    "is_exact",
    "range_inverse_sqrt",
    "residual_logdet",
    "residual_logdets",
]

#: Relative eigenvalue tolerance of every rank decision (on unit-diagonal matrices).
RANK_TOL = 1e-10
#: Residual variance (in units of the outputs' variance) at which a fit counts as exact.
EXACT_TOL = 1e-10


def range_inverse_sqrt(S: NDArray[np.float64], tol: float = RANK_TOL) -> NDArray[np.float64]:
    """Return W, shape (rank, d), with W S W^T = I on the numerical range of S.

    The eigenvalues of S above ``tol`` times the largest span its range; W = diag(w)^-1/2
    V^T over them. Directions below the tolerance are dropped, not regularised: a
    direction with no variance carries no canonical variate.

    Args:
        S: Symmetric positive semi-definite matrix, shape (d, d), unit diagonal (scale it
            first, so the tolerance is unit-free).
        tol: Relative eigenvalue tolerance.

    Returns:
        W, shape (rank, d), rank >= 0 (0 when S is zero).
    """
    w, V = np.linalg.eigh(S)
    keep = w > tol * max(float(w[-1]), np.finfo(float).tiny)
    return (V[:, keep] / np.sqrt(w[keep])).T


def full_range_inverse_factor(
    S: NDArray[np.float64], tol: float = RANK_TOL
) -> NDArray[np.float64] | None:
    """Return L^-1 (S = L L^T) when S provably has full numerical range, else None.

    The proof costs a Cholesky factor and its inverse instead of an eigendecomposition:
    trace(S^-1) = ||L^-1||_F^2 >= 1/lambda_min and lambda_max <= trace(S), so
    1/||L^-1||_F^2 > 2 tol trace(S) (the 2 a margin far above rounding) means every
    eigenvalue is above ``tol`` times the largest: the range that
    :func:`range_inverse_sqrt` keeps is all of S, and :func:`checked_cholesky` accepts
    S. None (a failed factor, or a bound that does not decide) leaves the decision to
    the eigenvalues.

    Args:
        S: Symmetric positive semi-definite matrix, shape (d, d), d >= 1.
        tol: Relative eigenvalue tolerance.
    """
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return None
    inverse, info = dtrtri(L, lower=1)
    if info != 0:
        return None
    inverse = np.tril(inverse)
    bound = float(np.einsum("ij,ij->", inverse, inverse))
    if not np.isfinite(bound) or bound * 2.0 * tol * float(np.trace(S)) >= 1.0:
        return None
    return inverse


def checked_cholesky(
    S: NDArray[np.float64], what: str, names: list[str] | None = None
) -> NDArray[np.float64]:
    """Return the lower Cholesky factor of a covariance of regressors, refusing a singular one.

    The decision is made on the correlation matrix (unit diagonal) against
    :data:`RANK_TOL`, not by whether the factorisation happens to break down.

    Args:
        S: Covariance of the regressors, shape (p, p).
        what: The fit it belongs to, for the message (e.g. ``order search at l=2``).
        names: Optional regressor names, to say which ones are dependent.

    Raises:
        SingularDataError: If a regressor has no variance or some combination of them
            has at most ``RANK_TOL`` of the largest variance.
    """
    std = np.sqrt(np.clip(np.diag(S), 0.0, None))
    if S.shape[0] == 0:
        return np.zeros((0, 0))
    if np.any(std == 0.0):
        dead = np.flatnonzero(std == 0.0).tolist()
        raise SingularDataError(
            f"{what}: regressor(s) {_named(dead, names)} have no variance over the scoring "
            f"rows, so the least squares has no unique solution; vary the inputs or record "
            f"more data"
        )
    corr = S / np.outer(std, std)
    if full_range_inverse_factor(corr) is not None:  # decided without the eigenvalues
        return np.linalg.cholesky(S)
    w, V = np.linalg.eigh(corr)
    if w[0] <= RANK_TOL * w[-1]:
        weights = np.abs(V[:, 0])
        involved = np.flatnonzero(weights >= 0.1 * weights.max()).tolist()
        raise SingularDataError(
            f"{what}: the regressors are linearly dependent over the scoring rows "
            f"(smallest eigenvalue {max(float(w[0]), 0.0):.1e} of their correlation matrix, "
            f"tolerance {RANK_TOL:g}; mainly {_named(involved, names)}), so the least "
            f"squares has no unique solution; vary the inputs or record more data"
        )
    return np.linalg.cholesky(S)


def _named(columns: list[int], names: list[str] | None) -> str:
    return str([names[c] for c in columns] if names else columns)


def is_exact(R_scaled: NDArray[np.float64]) -> bool:
    """Return whether a residual covariance of unit-variance outputs is an exact fit.

    Args:
        R_scaled: Residual covariance in units of the outputs' standard deviations,
            shape (q, q).
    """
    return bool(np.linalg.eigvalsh((R_scaled + R_scaled.T) / 2)[0] <= EXACT_TOL)


def residual_logdet(R_scaled: NDArray[np.float64], log_units: float = 0.0) -> float:
    """Return log|R| of a residual covariance, -inf for an exact fit.

    Args:
        R_scaled: Residual covariance of unit-variance outputs, shape (q, q).
        log_units: log|D|^2 of the output scaling D, added to give log|R| in the
            outputs' own units.

    Returns:
        log|R| in the outputs' units, or -inf when :func:`is_exact` holds.
    """
    if is_exact(R_scaled):
        return -math.inf
    sign, logdet = np.linalg.slogdet(R_scaled)
    return float(logdet) + log_units if sign > 0 else -math.inf


def residual_logdets(R_scaled: NDArray[np.float64], log_units: float = 0.0) -> NDArray[np.float64]:
    """Return :func:`residual_logdet` of each of a stack of residual covariances.

    One batched eigenvalue and one batched determinant call for the whole stack (every
    order's R(n) at once), each matrix given to the same LAPACK routines as one at a time.

    Args:
        R_scaled: Residual covariances of unit-variance outputs, shape (n, q, q).
        log_units: As for :func:`residual_logdet`.

    Returns:
        log|R| of each, shape (n,), -inf where :func:`is_exact` holds.
    """
    if R_scaled.shape[0] == 0:
        return np.zeros(0)
    smallest = np.linalg.eigvalsh((R_scaled + R_scaled.transpose(0, 2, 1)) / 2)[:, 0]
    sign, logdet = np.linalg.slogdet(R_scaled)
    exact = (smallest <= EXACT_TOL) | (sign <= 0)
    return np.where(exact, -math.inf, logdet + log_units)
