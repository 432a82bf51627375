"""The identified local predictive model of one object.

State-space form in canonical coordinates (Uchibe et al. 1998, eq. 2-3):

    mu(t+1) = A mu(t) + B u(t) + c_mu
    y(t)    = C mu(t) + D u(t) + c_y

with mu(t) = U_n (p(t) - p_mean) computed from the past vector
p(t) = [u(t-1); ...; u(t-l); y(t-1); ...; y(t-l)]. The offsets c_mu, c_y absorb the means
of the data, so the model works on raw pixels and raw commands.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.identification.windows import check_record, past_matrix, window_mask

__all__ = ["CVAModel"]


@dataclass(frozen=True, kw_only=True, eq=False)
class CVAModel:
    """A CVA model of one object: state estimator, dynamics and residual statistics.

    Attributes:
        l: Past horizon (lag) in samples.
        k: Future horizon in samples.
        n: State dimension.
        m: Number of inputs.
        q: Number of outputs (image features).
        U_n: State map, shape (n, l(m+q)): mu(t) = U_n (p(t) - p_mean).
        p_mean: Mean past vector, shape (l(m+q),).
        A: State transition, shape (n, n).
        B: Input matrix, shape (n, m).
        C: Output matrix, shape (q, n).
        D: Feed-through, shape (q, m).
        c_mu: State offset, shape (n,).
        c_y: Output offset, shape (q,).
        R: Covariance of the one-step prediction error of y, shape (q, q).
        logdet_R: log|R|.
        aic: Criterion value by order n (the criterion named by ``criterion``).
        criterion: The criterion that chose n: aic, aicc or bic.
        canonical_correlations: Canonical correlations of past and future, descending.
        variant: ``larimore`` (future inputs removed) or ``plain`` (CCA as in the paper).
        n_samples: Number of one-step residuals R was estimated from.
    """

    l: int
    k: int
    n: int
    m: int
    q: int
    U_n: NDArray[np.float64]
    p_mean: NDArray[np.float64]
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: NDArray[np.float64]
    c_mu: NDArray[np.float64]
    c_y: NDArray[np.float64]
    R: NDArray[np.float64]
    logdet_R: float
    aic: dict[int, float] = field(default_factory=dict)
    criterion: str = "aic"
    canonical_correlations: NDArray[np.float64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.float64)
    )
    variant: str = "larimore"
    n_samples: int = 0

    def state(
        self,
        u: NDArray[np.floating],
        y: NDArray[np.floating],
        episode: NDArray[np.integer] | None = None,
    ) -> NDArray[np.float64]:
        """Return the canonical states mu(t) of a record.

        Args:
            u: Inputs, shape (N, m).
            y: Outputs, shape (N, q); all-NaN rows mark "not visible".
            episode: Optional episode ids, shape (N,).

        Returns:
            Shape (N, n); a row is NaN where rows t-l .. t-1 are not all visible in one
            episode (the history is incomplete).
        """
        record = check_record(u, y, episode)
        self._check_dims(record.m, record.q)
        mu = np.full((record.u.shape[0], self.n), np.nan)
        rows = np.flatnonzero(window_mask(record, -self.l, -1))
        if rows.size:
            mu[rows] = (past_matrix(record, rows, self.l) - self.p_mean) @ self.U_n.T
        return mu

    def predict(
        self,
        u: NDArray[np.floating],
        y: NDArray[np.floating],
        episode: NDArray[np.integer] | None = None,
    ) -> NDArray[np.float64]:
        """Return one-step-ahead predictions y_hat(t) = C mu(t) + D u(t) + c_y.

        Args:
            u: Inputs, shape (N, m).
            y: Outputs, shape (N, q); all-NaN rows mark "not visible".
            episode: Optional episode ids, shape (N,).

        Returns:
            Shape (N, q); NaN rows where mu(t) is undefined.
        """
        mu = self.state(u, y, episode)
        u_arr = np.asarray(u, dtype=np.float64).reshape(mu.shape[0], self.m)
        return mu @ self.C.T + u_arr @ self.D.T + self.c_y

    def _check_dims(self, m: int, q: int) -> None:
        if (m, q) != (self.m, self.q):
            raise ValueError(
                f"CVAModel(m={self.m}, q={self.q}): got data with m={m} inputs and q={q} "
                f"outputs; use the model identified for this object"
            )
