"""Information criteria for the order n of a CVA model.

lambda(n) = n(2q + m) + qm + q(q+1)/2 free parameters (Uchibe et al. 1998, eq. 7, with
p = q outputs), and for N samples and residual covariance R:

- AIC(n)  = N log|R| + 2 lambda(n)                     (Akaike 1974; the paper's eq. 6)
- AICc(n) = AIC(n) + 2 lambda (lambda + 1) / (N - lambda - 1)   (Hurvich & Tsai 1989)
- BIC(n)  = N log|R| + lambda(n) log N                  (Schwarz 1978)
"""

from __future__ import annotations

import math

__all__ = ["CRITERIA", "information_criterion", "parameter_count"]

CRITERIA = ("aic", "aicc", "bic")


def parameter_count(n: int, m: int, q: int) -> int:
    """Return lambda(n), the number of free parameters of an order-n model (eq. 7)."""
    return n * (2 * q + m) + q * m + q * (q + 1) // 2


def information_criterion(criterion: str, n_samples: int, logdet_r: float, n_params: int) -> float:
    """Return the value of an information criterion.

    Args:
        criterion: One of ``aic``, ``aicc``, ``bic``.
        n_samples: Number of residuals N that R was estimated from.
        logdet_r: log|R| of the residual covariance.
        n_params: lambda(n).

    Raises:
        ValueError: If the criterion is unknown.
    """
    fit = n_samples * logdet_r
    if criterion == "aic":
        return fit + 2.0 * n_params
    if criterion == "aicc":
        denominator = n_samples - n_params - 1
        correction = 2.0 * n_params * (n_params + 1) / denominator if denominator > 0 else math.inf
        return fit + 2.0 * n_params + correction
    if criterion == "bic":
        return fit + n_params * math.log(n_samples)
    raise ValueError(f"criterion: expected one of {CRITERIA}, got {criterion!r}")
