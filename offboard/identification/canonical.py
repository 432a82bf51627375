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

Numerics: columns are scaled to unit variance first (CCA is invariant to it, and it makes
the eigenvalue floor unit-free); inverse square roots come from a symmetric
eigendecomposition with eigenvalues floored at ``eig_floor`` times the largest. No explicit
inverse of a covariance is formed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import IdentificationError

__all__ = ["CanonicalAnalysis", "canonical_analysis", "inverse_sqrt"]


@dataclass(frozen=True)
class CanonicalAnalysis:
    """The result of a canonical analysis.

    Attributes:
        J: Canonical weights, shape (r, r): row i maps a centred past vector to variate i.
        correlations: Canonical correlations, shape (min(r, kq),), descending.
        p_mean: Mean past vector over the windows, shape (r,).
    """

    J: NDArray[np.float64]
    correlations: NDArray[np.float64]
    p_mean: NDArray[np.float64]


def inverse_sqrt(S: NDArray[np.float64], eig_floor: float) -> NDArray[np.float64]:
    """Return the symmetric inverse square root of a covariance matrix.

    Eigenvalues below ``eig_floor`` times the largest are raised to that floor, so a
    nearly singular covariance gives a bounded (regularised) result.

    Args:
        S: Symmetric positive semi-definite matrix, shape (d, d).
        eig_floor: Relative floor on the eigenvalues, e.g. 1e-10.

    Returns:
        S^-1/2, shape (d, d).
    """
    w, V = np.linalg.eigh(S)
    w = np.maximum(w, eig_floor * max(float(w[-1]), np.finfo(float).tiny))
    return (V / np.sqrt(w)) @ V.T


def _project_out(X: NDArray[np.float64], Uf: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return X minus its least-squares projection on the columns of Uf."""
    coef, *_ = np.linalg.lstsq(Uf, X, rcond=None)
    return X - Uf @ coef


def _unit_scale(X: NDArray[np.float64], what: str) -> NDArray[np.float64]:
    """Return the column standard deviations of X, raising if a column is constant."""
    std = X.std(axis=0)
    scale = np.abs(X).max(axis=0)
    dead = std <= 1e-12 * np.maximum(scale, np.finfo(float).tiny)
    if dead.any():
        raise IdentificationError(
            f"{what}: column(s) {np.flatnonzero(dead).tolist()} have no variance over the "
            f"fitting windows, so the covariance is singular; vary the inputs (hold random "
            f"actions for random durations) or drop features that never change"
        )
    return std


def canonical_analysis(
    P: NDArray[np.float64],
    F: NDArray[np.float64],
    Uf: NDArray[np.float64] | None = None,
    *,
    eig_floor: float = 1e-10,
) -> CanonicalAnalysis:
    """Canonical analysis of past vectors against future outputs.

    Args:
        P: Past vectors, shape (N, r), one window per row.
        F: Future outputs, shape (N, kq).
        Uf: Future inputs, shape (N, km), or None for plain CCA.
        eig_floor: Relative eigenvalue floor for the inverse square roots.

    Returns:
        The canonical weights, correlations and past mean.

    Raises:
        IdentificationError: If a past or future column has no variance (after removing
            the future inputs' effect).
    """
    p_mean = P.mean(axis=0)
    Pc, Fc = P - p_mean, F - F.mean(axis=0)
    if Uf is not None:
        Uc = Uf - Uf.mean(axis=0)
        Pc, Fc = _project_out(Pc, Uc), _project_out(Fc, Uc)
        past_what = "past vector (after removing the future inputs' effect)"
    else:
        past_what = "past vector"
    p_std = _unit_scale(Pc, past_what)
    f_std = _unit_scale(Fc, "future outputs")
    Pn, Fn = Pc / p_std, Fc / f_std
    n = P.shape[0]
    Wp = inverse_sqrt(Pn.T @ Pn / n, eig_floor)
    Wf = inverse_sqrt(Fn.T @ Fn / n, eig_floor)
    Uaux, s, _ = np.linalg.svd(Wp @ (Pn.T @ Fn / n) @ Wf)
    J = (Uaux.T @ Wp) / p_std
    return CanonicalAnalysis(J=J, correlations=np.clip(s, 0.0, 1.0), p_mean=p_mean)
