"""The held-out folds of one lag, all at once: their canonical analyses and residual sums.

Every fold of :func:`~cvarl.offboard.identification.folds.out_of_fold_logdets` runs the
same small linear algebra on matrices of the same shapes (a canonical analysis of its
fitting windows, then the nested regressions of :func:`~cvarl.offboard.identification.
folds.held_out_sums`). One fold at a time that is some 80 NumPy calls on matrices below
100 x 100, whose call overhead costs more than their arithmetic; here each step is one
call on the stack of all folds (NumPy's linear algebra loops over the stack in C, with the
same LAPACK routines).

The stacked path decides nothing on its own. It runs only where every fold is proved
regular: whitened by Cholesky factors whose inverse bounds every eigenvalue above the
rank tolerance (:func:`~cvarl.offboard.identification.rank.full_range_inverse_factor`),
no dead column, regressors that
:func:`~cvarl.offboard.identification.rank.checked_cholesky` would accept by the same
proof. Anything else returns None and the caller runs the folds one by one, which finds
and names the problem. Results agree with the one-by-one path to rounding
(tests/offboard/test_cva_fast.py).

Names as in :mod:`~cvarl.offboard.identification.canonical` and
:mod:`~cvarl.offboard.identification.folds`; a leading axis f runs over the folds.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.identification.canonical import DEAD_RATIO
from cvarl.offboard.identification.lagfit import LagFit
from cvarl.offboard.identification.moments import LaggedMoments
from cvarl.offboard.identification.rank import RANK_TOL

__all__ = ["stacked_canonical_weights", "stacked_held_out_sums"]


def _inverse_factors(S: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Return L_f^-1 for every matrix of the stack S_f = L_f L_f^T, if each is proved regular.

    The proof is that of :func:`~cvarl.offboard.identification.rank.full_range_inverse_factor`
    on each S_f (unit diagonal assumed, as there): 1/||L^-1||_F^2 > 2 tol trace(S).
    """
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return None
    inverse = np.linalg.inv(L)
    bound = np.einsum("fij,fij->f", inverse, inverse)
    trace = np.einsum("fii->f", S)
    if not np.all(np.isfinite(bound)) or np.any(bound * 2.0 * RANK_TOL * trace >= 1.0):
        return None
    return np.tril(inverse)


def stacked_canonical_weights(
    cov: NDArray[np.float64],
    second: NDArray[np.float64],
    past: NDArray[np.intp],
    future: NDArray[np.intp],
    future_inputs: NDArray[np.intp] | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Return every fold's canonical weights and correlations, or None (not proved regular).

    :func:`~cvarl.offboard.identification.canonical.canonical_weights` with
    ``whitening="cholesky"``, on the stack of the folds' window covariances.

    Args:
        cov: Covariances of the stacked windows, shape (f, D, D).
        second: Their columns' mean squares, shape (f, D).
        past: Columns of the past vector (r of them).
        future: Columns of the future outputs (kq of them).
        future_inputs: Columns of the future inputs, or None for plain CCA.

    Returns:
        (J, correlations), shapes (f, r, r) and (f, min(r, kq)), or None when a fold's
        past, future or future inputs are not proved of full numerical range, or a column
        is dead (:func:`canonical_weights` then says which).
    """
    both = np.concatenate([past, future])
    S = cov[:, both[:, None], both]
    if future_inputs is not None:
        u_var = np.einsum("fii->fi", cov)[:, future_inputs]
        u_std = np.sqrt(np.where(u_var > 0, u_var, 1.0))
        Suu = cov[:, future_inputs[:, None], future_inputs] / (
            u_std[:, :, None] * u_std[:, None, :]
        )
        Wu = _inverse_factors(Suu)
        if Wu is None:
            return None
        explained = Wu @ (cov[:, future_inputs[:, None], both] / u_std[:, :, None])
        S = S - explained.transpose(0, 2, 1) @ explained
    variance = np.einsum("fii->fi", S)
    if np.any(variance <= DEAD_RATIO * second[:, both]):
        return None
    r = past.size
    std = np.sqrt(variance)
    Sn = S / (std[:, :, None] * std[:, None, :])
    Wp = _inverse_factors(Sn[:, :r, :r])
    Wf = _inverse_factors(Sn[:, r:, r:])
    if Wp is None or Wf is None:
        return None
    U, s, _ = np.linalg.svd(Wp @ Sn[:, :r, r:] @ Wf.transpose(0, 2, 1))
    return (U.transpose(0, 2, 1) @ Wp) / std[:, None, :r], np.clip(s, 0.0, 1.0)


def _stack(parts: list[LaggedMoments]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the means and covariances of ``parts``, stacked: (f, D) and (f, D, D)."""
    return np.stack([p.mean for p in parts]), np.stack([p.cov for p in parts])


def stacked_held_out_sums(
    fit: LagFit,
    windows: list[LaggedMoments],
    trains: list[LaggedMoments],
    tests: list[LaggedMoments],
    variant: str,
    m: int,
) -> NDArray[np.float64] | None:
    """Return the sum over the folds of every order's held-out e e^T, or None.

    Args:
        fit: The lag's all-windows analysis (its l, k and n_max).
        windows: Each fold's fitting windows (all windows less those touching its block).
        trains: Each fold's train scoring moments (lags -score_lag .. 0).
        tests: Each fold's test scoring moments.
        variant: ``larimore`` or ``plain``.
        m: Number of inputs.

    Returns:
        Shape (n_max, q, q): sum_f of :func:`~cvarl.offboard.identification.folds.
        held_out_sums` of fold f; None when a fold is not proved regular, or has fewer
        canonical variates than ``fit`` (then the folds are run one by one).
    """
    l, k = fit.l, fit.k
    head = windows[0]
    past = head.past(l)
    future_inputs = head.columns(range(k), True) if variant == "larimore" else None
    w_cov = np.stack([w.cov for w in windows])
    second = np.stack([w.second for w in windows])
    analysis = stacked_canonical_weights(
        w_cov, second, past, head.columns(range(k), False), future_inputs
    )
    n_max = fit.n_max
    if analysis is None or analysis[1].shape[1] < n_max:
        return None
    J = analysis[0]
    # [u(t); z_1..n_max(t); y(t)] = M_f h(t) over the scoring lags -score_lag .. 0.
    score = trains[0]
    u_now, y_now = score.columns([0], True), score.columns([0], False)
    score_past = score.past(l)
    width = score.gram.shape[0]
    p = m + n_max
    M = np.zeros((len(trains), p + y_now.size, width))
    M[:, np.arange(m), u_now] = 1.0
    M[:, m:p, score_past] = J[:, :n_max]
    M[:, p + np.arange(y_now.size), y_now] = 1.0
    train_mean, train_cov = _stack(trains)
    test_mean, test_cov = _stack(tests)
    Mt = M.transpose(0, 2, 1)
    train_mean, train_C = np.einsum("fij,fj->fi", M, train_mean), M @ train_cov @ Mt
    test_mean, test_C = np.einsum("fij,fj->fi", M, test_mean), M @ test_cov @ Mt
    Cxx = train_C[:, :p, :p]
    std = np.sqrt(np.einsum("fii->fi", Cxx))
    if np.any(std == 0.0):
        return None
    if _inverse_factors(Cxx / (std[:, :, None] * std[:, None, :])) is None:
        return None
    Linv = np.tril(np.linalg.inv(np.linalg.cholesky(Cxx)))
    B = Linv @ train_C[:, :p, p:]
    shift = test_mean - train_mean
    X = test_C + shift[:, :, None] * shift[:, None, :]
    half = Linv @ X[:, :p]
    W_ww = half[:, :, :p] @ Linv.transpose(0, 2, 1)
    D = np.tril(W_ww, -1) @ B - half[:, :, p:]
    steps = B[:, :, :, None] * D[:, :, None, :]
    diag = np.einsum("fii->fi", W_ww)
    steps = (
        steps
        + steps.transpose(0, 1, 3, 2)
        + diag[:, :, None, None] * (B[:, :, :, None] * B[:, :, None, :])
    )
    n_test = np.array([t.n_rows for t in tests], dtype=float)
    sums = X[:, None, p:, p:] + np.cumsum(steps, axis=1)[:, m:p]
    return np.einsum("f,fnij->nij", n_test, sums)
