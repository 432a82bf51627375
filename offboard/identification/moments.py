"""Sample moments of lagged windows: the one pass over the data that CVA needs.

Every quantity of :mod:`~cvarl.offboard.identification` (the canonical analysis,
the order regressions, the model's least squares) is a function of the mean and
covariance of the stacked window h(t) = [x(t+first); ...; x(t+last)], x(t) = [u(t); y(t)],
over a set of rows t. This module computes them in one pass (lagged products of contiguous
slices of the channels, no window copied out) and maps them through linear functions of h(t).

Numerics: the channels of x are centred and scaled to unit variance over the visible rows
before the products are summed (:class:`Channels`), so the covariance (the raw second
moment minus the outer product of the mean) loses no digits to large means, such as
image features in pixels.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.identification.windows import Record

__all__ = ["Channels", "LaggedMoments", "block_moments", "lagged_moments", "pooled"]


@dataclass(frozen=True)
class Channels:
    """The channels x(t) = [u(t); y(t)] of a record, centred and scaled.

    Attributes:
        x: Scaled channels, shape (N, m + q): (x - offset) / scale; rows that are not
            visible hold zeros (no usable window touches them).
        offset: Channel means over the visible rows, shape (m + q,).
        scale: Channel standard deviations over the visible rows (1 where a channel is
            constant), shape (m + q,).
        m: Number of inputs (the first m channels).
    """

    x: NDArray[np.float64]
    offset: NDArray[np.float64]
    scale: NDArray[np.float64]
    m: int

    @classmethod
    def of(cls, record: Record) -> Channels:
        """Return the scaled channels of a record."""
        x = np.concatenate([record.u, record.y], axis=1)
        hidden = ~record.visible
        some_hidden = bool(hidden.any())
        if some_hidden:
            x[hidden] = 0.0
        n_visible = int(record.visible.sum())
        weight = record.visible / max(n_visible, 1)
        offset = weight @ x
        scaled = x - offset
        if some_hidden:
            scaled[hidden] = 0.0
        scale = np.sqrt(weight @ (scaled * scaled))
        # A constant channel (up to rounding of its mean) becomes exactly zero, so the
        # canonical analysis sees it as constant and says so. max|x| <= sqrt(sum x^2) =
        # sqrt(N (scale^2 + offset^2)): where twice that bound already passes the test,
        # the channel is not constant, and the slow column maximum is not needed.
        bound = 2.0 * np.sqrt(max(n_visible, 1) * (scale * scale + offset * offset))
        if np.any(scale <= 1e-12 * np.maximum(bound, 1e-300)):
            largest = np.abs(x).max(axis=0, initial=0.0)
            constant = scale <= 1e-12 * np.maximum(largest, 1e-300)
            scaled[:, constant] = 0.0
            scale = np.where(constant, 1.0, scale)
        scaled /= scale
        return cls(x=np.ascontiguousarray(scaled), offset=offset, scale=scale, m=record.m)

    @property
    def d(self) -> int:
        """Number of channels m + q."""
        return self.x.shape[1]


@dataclass(frozen=True)
class LaggedMoments:
    """Mean and covariance of h(t) = [x(t+first); ...; x(t+last)] over a set of rows.

    Column ``(lag - first) * d + c`` of h holds channel c of x(t + lag).

    The moments keep the sums over their rows (which add and subtract exactly as the
    row sets do: :meth:`minus`, :func:`pooled`); the mean and covariance are taken from
    them when first asked for.

    Attributes:
        first: Offset of the first lag in the window.
        last: Offset of the last lag.
        d: Channels per lag.
        m: Inputs among the channels (channels 0 .. m-1 are u, the rest y).
        n_rows: Number of rows t the moments are taken over.
        gram: Sum of h h^T over the rows, shape (D, D).
        total: Sum of h over the rows, shape (D,).
    """

    first: int
    last: int
    d: int
    m: int
    n_rows: int
    gram: NDArray[np.float64]
    total: NDArray[np.float64]

    @functools.cached_property
    def mean(self) -> NDArray[np.float64]:
        """Mean of h, shape (D,)."""
        return self.total / max(self.n_rows, 1)

    @functools.cached_property
    def cov(self) -> NDArray[np.float64]:
        """Covariance of h (normalised by ``n_rows``), shape (D, D)."""
        cov = self.gram / max(self.n_rows, 1) - np.outer(self.mean, self.mean)
        return (cov + cov.T) / 2

    @functools.cached_property
    def second(self) -> NDArray[np.float64]:
        """Mean of h h^T's diagonal, shape (D,): the scale of each column."""
        return np.diag(self.gram) / max(self.n_rows, 1)

    def columns(self, lags: range | list[int], inputs: bool) -> NDArray[np.intp]:
        """Return the columns of the inputs (or outputs) at the given lags, lag-major.

        Args:
            lags: Lags, each in first .. last.
            inputs: True for the m input channels, False for the q output channels.
        """
        channels = np.arange(self.m) if inputs else np.arange(self.m, self.d)
        return np.concatenate([(lag - self.first) * self.d + channels for lag in lags])

    def past(self, l: int, shift: int = 0) -> NDArray[np.intp]:
        """Return the columns of p(t + shift) = [u(t+shift-1..t+shift-l); y(...)]."""
        lags = range(shift - 1, shift - l - 1, -1)
        return np.concatenate([self.columns(lags, True), self.columns(lags, False)])

    def minus(self, part: LaggedMoments) -> LaggedMoments:
        """Return the moments over these rows without the rows of ``part`` (a subset).

        Sums are additive over rows, so leaving rows out costs a pass over those rows
        only: the out-of-fold scoring takes each fold's fitting moments this way.
        """
        return dataclasses.replace(
            self,
            n_rows=self.n_rows - part.n_rows,
            gram=self.gram - part.gram,
            total=self.total - part.total,
        )

    def plus(self, part: LaggedMoments) -> LaggedMoments:
        """Return the moments over these rows and the rows of ``part`` (disjoint from them)."""
        return pooled((self, part))

    def restricted(self, first: int, last: int) -> LaggedMoments:
        """Return the moments of the lags first .. last only (within this window's)."""
        cols = slice((first - self.first) * self.d, (last - self.first + 1) * self.d)
        return dataclasses.replace(
            self, first=first, last=last, gram=self.gram[cols, cols], total=self.total[cols]
        )

    def mapped(
        self, M: NDArray[np.float64], offset: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the mean and covariance of v(t) = M h(t) + offset over the same rows."""
        return M @ self.mean + offset, M @ self.cov @ M.T


def _window_view(x: NDArray[np.float64], span: int) -> NDArray[np.float64]:
    """Return a read-only view whose row s is [x(s); ...; x(s + span - 1)]."""
    n_rows, d = x.shape
    return np.lib.stride_tricks.as_strided(
        x, shape=(n_rows - span + 1, span * d), strides=x.strides, writeable=False
    )


def _edge_products(
    x: NDArray[np.float64], starts: NDArray[np.intp], span: int
) -> NDArray[np.float64]:
    """Return sum_r x(s_ir)^T [x(s_ir); ...; x(s_ir + span - 1)] for each row i of ``starts``.

    Shape (i, d, span * d); rows of the window past the end of x are clipped to its last.
    """
    rows = np.minimum(starts[:, :, None] + np.arange(span), x.shape[0] - 1)
    windows = x[rows].reshape(*starts.shape, -1)  # (i, runs, span * d)
    return np.matmul(x[starts].transpose(0, 2, 1), windows)


def _gram(
    x: NDArray[np.float64], rows: NDArray[np.intp], first: int, span: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (sum of h h^T, sum of h) over ``rows`` for windows of ``span`` lags from ``first``.

    The windows of consecutive rows overlap, so the Gram matrix is block Toeplitz up to
    the ends of each run of consecutive rows: block (i, i+D) = sum_t x(t+first+i)
    x(t+first+i+D)^T is block (i-1, i-1+D) plus the products one row past each run's end
    minus those at its start. The first block row, sum_t x(t+first) x(t+first+j)^T, is
    one product per lag j of the row-weighted channels w(s) x(s) (w the indicator of the
    window starts s = t+first) with the channels shifted by j: contiguous slices, so no
    window is ever copied out. The other block rows cost two products over the run ends
    each, so the pass costs about 2/span of forming h^T h. At most ``span`` rows are
    summed from their stacked windows instead (the margins and edges of the held-out
    folds), which is ten times cheaper there.
    """
    d = x.shape[1]
    if rows.size <= span:  # a few rows: their windows, stacked, are the cheaper way
        h = _window_view(x, span)[rows + first]
        return h.T @ h, h.sum(axis=0)
    lo, hi = int(rows[0]) + first, int(rows[-1]) + first + 1
    # Channels-major copies: BLAS takes their column slices without copying them again.
    xt = np.ascontiguousarray(x[lo : hi + span - 1].T)
    weighted = np.empty((d + 1, hi - lo))
    weighted[d] = 0.0
    weighted[d, rows + first - lo] = 1.0
    np.multiply(xt[:, : hi - lo], weighted[d], out=weighted[:d])
    top = np.empty((d, span * d))
    total = np.empty(span * d)
    for j in range(span):
        block = weighted @ xt[:, j : j + hi - lo].T  # last row: the sum of x(s + j)
        top[:, j * d : (j + 1) * d] = block[:d]
        total[j * d : (j + 1) * d] = block[d]
    run_starts = rows[np.r_[True, np.diff(rows) != 1]] + first
    run_ends = rows[np.r_[np.diff(rows) != 1, True]] + first
    gram = np.zeros((span * d, span * d))
    gram[:d] = top
    if span > 1:
        # The products at every run end and start for every block row i at once, each
        # the same (d x runs) @ (runs x width) product as row by row; columns past a row's
        # width (clipped rows of x) are computed and never used.
        steps = np.arange(1, span)[:, None]
        into = _edge_products(x, run_ends + steps, span)
        out = _edge_products(x, run_starts + steps - 1, span)
        for i in range(1, span):
            width = (span - i) * d
            gram[i * d : (i + 1) * d, i * d :] = (
                gram[(i - 1) * d : i * d, (i - 1) * d : (i - 1) * d + width]
                + into[i - 1, :, :width]
                - out[i - 1, :, :width]
            )
    for i in range(span - 1):
        gram[(i + 1) * d :, i * d : (i + 1) * d] = gram[i * d : (i + 1) * d, (i + 1) * d :].T
    return gram, total


def lagged_moments(
    channels: Channels, rows: NDArray[np.intp], first: int, last: int
) -> LaggedMoments:
    """Return the moments of the stacked windows h(t) over ``rows``.

    Args:
        channels: The record's scaled channels.
        rows: Sorted rows t, each with rows t+first .. t+last inside the record.
        first: Offset of the first lag (e.g. -l).
        last: Offset of the last lag (e.g. k - 1).

    Returns:
        The moments, in scaled channel units.
    """
    if rows.size:
        gram, total = _gram(channels.x, rows, first, last - first + 1)
    else:
        width = (last - first + 1) * channels.d
        gram, total = np.zeros((width, width)), np.zeros(width)
    return LaggedMoments(
        first=first,
        last=last,
        d=channels.d,
        m=channels.m,
        n_rows=int(rows.size),
        gram=gram,
        total=total,
    )


def block_moments(
    channels: Channels, rows: NDArray[np.intp], first: int, last: int, edges: NDArray[np.intp]
) -> tuple[LaggedMoments, ...]:
    """Return the moments of h(t) over the rows in each block edges[b] <= t < edges[b+1].

    The blocks partition the rows (given every row lies in edges[0] .. edges[-1] - 1), so
    :func:`pooled` of the result is the moments over all ``rows``, from the same one pass
    over the data: the held-out scorings need each time block's moments and all of them.
    """
    cuts = np.searchsorted(rows, edges)
    return tuple(
        lagged_moments(channels, rows[a:b], first, last) for a, b in itertools.pairwise(cuts)
    )


def pooled(parts: tuple[LaggedMoments, ...] | list[LaggedMoments]) -> LaggedMoments:
    """Return the moments over the union of the (disjoint) row sets of ``parts``."""
    gram, total = parts[0].gram, parts[0].total
    for part in parts[1:]:
        gram, total = gram + part.gram, total + part.total
    n_rows = sum(part.n_rows for part in parts)
    return dataclasses.replace(parts[0], n_rows=n_rows, gram=gram, total=total)
