"""Canonical analysis of past against future: the core of CVA.

Given past vectors P (N, r), future outputs F (N, kq) and optionally future inputs
Uf (N, km), one sample per row, this finds the canonical weights J such that the
canonical variates z(t) = J (p(t) - p_mean) are ordered by their correlation with the
future (Uchibe et al. 1998, eq. 4-5):

    Spp^-1/2 Spf Sff^-1/2 = Uaux Saux Vaux^T,   J = Uaux^T Spp^-1/2.

With future inputs given (Larimore's CVA, the default of :func:`fit_cva`), P and F are
first projected onto the orthogonal complement of the future-input rows (P/U⊥, F/U⊥;
Van Overschee & De Moor 1996, §3.3; Larimore 1990), so the correlation that a future
input explains (an action held over the past and the future) is not taken for state.

:func:`canonical_weights` works on the covariance of the stacked [p; f; u_f] windows
(one pass over the data, see :mod:`~cvarl.offboard.identification.moments`): the
projection is then a Schur complement of covariance blocks. :func:`canonical_analysis`
is the same analysis of data matrices.

Numerics: columns are scaled to unit variance first (CCA is invariant to it, and it makes
the rank tolerance unit-free); inverse square roots come from a symmetric
eigendecomposition restricted to the numerical range, eigenvalues above ``rank_tol``
(:data:`~cvarl.offboard.identification.rank.RANK_TOL`) times the largest
(:func:`~cvarl.offboard.identification.rank.range_inverse_sqrt`). A past or future whose
covariance is singular (a noiseless trajectory, where y(t-2) is a linear function of
y(t-1); repeated frames) is analysed in that range: it has as many canonical variates as
its rank, every one with unit variance, instead of variates along directions of no
variance that were rounding noise scaled up (and so differed between CPUs). No explicit
inverse of a covariance is formed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.identification.rank import (
    RANK_TOL,
    full_range_inverse_factor,
    range_inverse_sqrt,
)
from cvarl.shared.errors import SingularDataError

__all__ = ["DEAD_RATIO", "CanonicalAnalysis", "canonical_analysis", "canonical_weights"]

#: A column is dead when its variance is at most this times its mean square.
DEAD_RATIO = 1e-14


@dataclass(frozen=True)
class CanonicalAnalysis:
    """The result of a canonical analysis.

    Attributes:
        J: Canonical weights, shape (rank_p, r): row i maps a centred past vector to
            variate i; rank_p <= r is the numerical rank of the past's covariance.
        correlations: Canonical correlations, shape (min(rank_p, rank_f),), descending
            (rank_f <= kq the numerical rank of the future's).
        p_mean: Mean past vector over the windows, shape (r,).
    """

    J: NDArray[np.float64]
    correlations: NDArray[np.float64]
    p_mean: NDArray[np.float64]


def _dead_columns(variance: NDArray[np.float64], second: NDArray[np.float64]) -> NDArray[np.intp]:
    """Return the columns whose variance is at rounding level of their mean square.

    A variance below ``DEAD_RATIO`` times the column's mean square (a standard deviation
    below about 1e-7 of its RMS) is what a constant column leaves after centring, or a
    column inside the span of the future inputs after the projection.
    """
    return np.flatnonzero(variance <= DEAD_RATIO * second)


def _raise_dead(dead: NDArray[np.intp], what: str) -> None:
    if dead.size:
        raise SingularDataError(
            f"{what}: column(s) {dead.tolist()} have no variance over the "
            f"fitting windows, so the covariance is singular; vary the inputs (hold random "
            f"actions for random durations) or drop features that never change"
        )


def _cholesky_whitening(S: NDArray[np.float64], tol: float) -> NDArray[np.float64]:
    """Return L^-1 when S has full numerical range, else :func:`range_inverse_sqrt`'s W."""
    if S.shape[0]:
        inverse = full_range_inverse_factor(S, tol)
        if inverse is not None:
            return inverse
    return range_inverse_sqrt(S, tol)


def canonical_weights(
    cov: NDArray[np.float64],
    second: NDArray[np.float64],
    past: NDArray[np.intp],
    future: NDArray[np.intp],
    future_inputs: NDArray[np.intp] | None = None,
    *,
    rank_tol: float = RANK_TOL,
    whitening: str = "eigh",
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Canonical analysis from the covariance of stacked [past; future; future inputs].

    The projection onto the orthogonal complement of the future inputs is the Schur
    complement S - S_.u Suu^+ S_u. (Suu^+ the pseudo-inverse on Suu's numerical range).

    ``whitening="eigh"`` (default) whitens each block by its eigendecomposition;
    ``"cholesky"`` by the inverse Cholesky factor wherever
    :func:`~cvarl.offboard.identification.rank.full_range_inverse_factor` proves the
    block has full numerical range (the eigendecomposition otherwise), a fifth of the
    cost. Both give the same canonical correlations and the same nested subspaces of
    variates (any whitening W S W^T = I differs by an orthogonal factor, which the SVD
    absorbs), to rounding (tests/offboard/test_cva_fast.py: 1e-10), but the signs of
    the weights' rows are the SVD's choice on a different matrix, so only the held-out
    folds, which use the variates' subspaces and not their signs, take ``"cholesky"``.

    Args:
        cov: Covariance of the stacked vectors over the windows, shape (D, D).
        second: Mean square of each stacked column, shape (D,) (the dead-column scale).
        past: Columns of cov holding the past vector p(t), in its order (r of them).
        future: Columns holding the future outputs f(t) (kq of them).
        future_inputs: Columns holding the future inputs, or None for plain CCA.
        rank_tol: Relative eigenvalue tolerance of the numerical ranges.
        whitening: ``"eigh"`` or ``"cholesky"``, as above.

    Returns:
        (J, correlations): weights, shape (rank_p, r), in the coordinates of cov's
        columns, and canonical correlations, shape (min(rank_p, rank_f),), descending;
        rank_p and rank_f are the numerical ranks of the past's and the future's
        covariance (r and kq unless they are singular).

    Raises:
        SingularDataError: If a past or future column has no variance (after removing
            the future inputs' effect).
    """
    whiten = _cholesky_whitening if whitening == "cholesky" else range_inverse_sqrt
    both = np.concatenate([past, future])
    S = cov[np.ix_(both, both)]
    if future_inputs is not None:
        u_var = np.diag(cov)[future_inputs]
        u_std = np.sqrt(np.where(u_var > 0, u_var, 1.0))
        Suu = cov[np.ix_(future_inputs, future_inputs)] / np.outer(u_std, u_std)
        explained = whiten(Suu, rank_tol) @ (cov[np.ix_(future_inputs, both)] / u_std[:, None])
        S = S - explained.T @ explained
        past_what = "past vector (after removing the future inputs' effect)"
    else:
        past_what = "past vector"
    r = past.size
    variance = np.diag(S)
    _raise_dead(_dead_columns(variance[:r], second[past]), past_what)
    _raise_dead(_dead_columns(variance[r:], second[future]), "future outputs")
    std = np.sqrt(variance)
    Sn = S / np.outer(std, std)
    Wp = whiten(Sn[:r, :r], rank_tol)
    Wf = whiten(Sn[r:, r:], rank_tol)
    Uaux, s, _ = np.linalg.svd(Wp @ Sn[:r, r:] @ Wf.T)
    J = (Uaux.T @ Wp) / std[:r]
    return J, np.clip(s, 0.0, 1.0)


def canonical_analysis(
    P: NDArray[np.float64],
    F: NDArray[np.float64],
    Uf: NDArray[np.float64] | None = None,
    *,
    rank_tol: float = RANK_TOL,
) -> CanonicalAnalysis:
    """Canonical analysis of past vectors against future outputs.

    Args:
        P: Past vectors, shape (N, r), one window per row.
        F: Future outputs, shape (N, kq).
        Uf: Future inputs, shape (N, km), or None for plain CCA.
        rank_tol: Relative eigenvalue tolerance of the numerical ranges.

    Returns:
        The canonical weights, correlations and past mean.

    Raises:
        SingularDataError: If a past or future column has no variance (after removing
            the future inputs' effect).
    """
    blocks = [P, F] if Uf is None else [P, F, Uf]
    Z = np.concatenate(blocks, axis=1)
    mean = Z.mean(axis=0)
    Zc = Z - mean
    cov = Zc.T @ Zc / Z.shape[0]
    r, f = P.shape[1], F.shape[1]
    columns = np.arange(Z.shape[1])
    future_inputs = None if Uf is None else columns[r + f :]
    J, correlations = canonical_weights(
        cov,
        np.mean(Z * Z, axis=0),
        columns[:r],
        columns[r : r + f],
        future_inputs,
        rank_tol=rank_tol,
    )
    return CanonicalAnalysis(J=J, correlations=correlations, p_mean=mean[:r])
