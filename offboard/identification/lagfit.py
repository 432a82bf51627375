"""The canonical analysis of one lag: which windows it uses and what it keeps.

For a lag l and future horizon k, :func:`window_rows` picks the rows t whose window
t-l .. t+k-1 lies inside one episode and is visible throughout, and refuses too few of
them (:func:`windows_needed`). :func:`analyse_lag` runs the canonical analysis of the past
p(t) against the future on those windows' moments
(:mod:`~cvarl.offboard.identification.moments`,
:mod:`~cvarl.offboard.identification.canonical`) and returns a :class:`LagFit`;
:func:`analyse_windows` does the same from moments already summed (the held-out folds
subtract rows from the all-rows moments). :func:`regression_rows` are the rows that the
order regressions and the model's least squares use: a full past of l steps.

Names: m inputs u, q outputs y, J the canonical weights on the scaled past vector p(t),
r = l(m+q) its length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.identification.canonical import canonical_weights
from cvarl.offboard.identification.moments import (
    Channels,
    LaggedMoments,
    block_moments,
    lagged_moments,
    pooled,
)
from cvarl.offboard.identification.windows import Record, window_mask
from cvarl.shared.errors import IdentificationError

__all__ = [
    "TIE_TOL",
    "LagFit",
    "analyse_lag",
    "analyse_windows",
    "regression_rows",
    "window_rows",
    "windows_needed",
]

#: Canonical correlations closer than this are tied (see ``LagFit.orders``).
TIE_TOL = 1e-9


@dataclass(frozen=True)
class LagFit:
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
        window_blocks: The same moments split by time block (the held-out folds'
            blocks, :func:`~cvarl.offboard.identification.folds.fold_edges`), whose pooled
            moments are ``windows``; empty when the analysis was asked for no blocks.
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
    window_blocks: tuple[LaggedMoments, ...] = ()

    @property
    def orders(self) -> tuple[int, ...]:
        """The orders scored: 1 .. n_max, except those that split a tie of correlations.

        Canonical variates with equal correlations (within ``TIE_TOL``: in practice the
        correlations of exactly 1 of noiseless data) are unique only as a subspace; the
        SVD returns any rotation of them, and which one depends on the BLAS kernel. An
        order that takes part of such a block scores an arbitrary part, so it is not
        scored; orders at the block's edges are the same on every CPU.
        """
        s = self.correlations
        return tuple(
            n for n in range(1, self.n_max + 1) if n == s.size or s[n - 1] - s[n] > TIE_TOL
        )


def windows_needed(record: Record, l: int, k: int) -> int:
    """Return the fewest usable windows that the canonical analysis of lag l, k accepts.

    Twice the number of covariance entries' worth of rows per stacked column, 2(2D + 1)
    for D = l(m+q) + k(q+m) columns: below it the past and future covariances are too
    poorly determined for their inverse square roots.
    """
    return 2 * (2 * (l * (record.m + record.q) + k * (record.q + record.m)) + 1)


def window_rows(record: Record, l: int, k: int) -> NDArray[np.intp]:
    """Rows t whose window t-l .. t+k-1 is usable, checking there are enough of them."""
    if l < 1 or k < 1:
        raise IdentificationError(f"l and k: expected >= 1, got l={l}, k={k}")
    rows = np.flatnonzero(window_mask(record, -l, k - 1))
    need = windows_needed(record, l, k)
    if rows.size < need:
        raise IdentificationError(
            f"too few usable windows for l={l}, k={k}: got {rows.size}, need at least {need} "
            f"(each window spans {l + k} consecutive visible rows of one episode, so one "
            f"episode needs {need + l + k - 1} rows); record more data or lower l and k"
        )
    return rows


def analyse_lag(
    record: Record,
    channels: Channels,
    l: int,
    k: int,
    variant: str,
    edges: NDArray[np.intp] | None = None,
) -> LagFit:
    """Run the canonical analysis for lag l and future horizon k on all usable windows.

    With time-block ``edges`` the windows' moments are summed block by block in the one
    pass (the held-out folds take each block's from the fit, ``LagFit.window_blocks``).
    """
    rows = window_rows(record, l, k)
    if edges is None:
        return analyse_windows(lagged_moments(channels, rows, -l, k - 1), rows, l, k, variant)
    blocks = block_moments(channels, rows, -l, k - 1, edges)
    return analyse_windows(pooled(blocks), rows, l, k, variant, window_blocks=blocks)


def analyse_windows(
    moments: LaggedMoments,
    rows: NDArray[np.intp],
    l: int,
    k: int,
    variant: str,
    *,
    window_blocks: tuple[LaggedMoments, ...] = (),
    whitening: str = "eigh",
) -> LagFit:
    """Run the canonical analysis from the moments of the windows at ``rows``.

    ``whitening`` is that of :func:`~cvarl.offboard.identification.canonical.canonical_weights`.
    """
    past = moments.past(l)
    future_inputs = moments.columns(range(k), True) if variant == "larimore" else None
    J, correlations = canonical_weights(
        moments.cov,
        moments.second,
        past,
        moments.columns(range(k), False),
        future_inputs,
        whitening=whitening,
    )
    q = moments.d - moments.m
    return LagFit(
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
        window_blocks=window_blocks,
    )


def regression_rows(record: Record, l: int) -> NDArray[np.intp]:
    """Rows t whose rows t-l .. t are all visible in one episode (p(t) and y(t) exist)."""
    return np.flatnonzero(window_mask(record, -l, 0))
