"""Data as robots record it: validation and the windows that CVA may use.

A record is ``u`` (N, m) motor commands and ``y`` (N, q) image features of one object,
row t pairing the command u(t) chosen at step t with the features y(t) seen at step t.
An optional ``episode`` (N,) holds episode ids. A row of ``y`` that is all NaN marks "not
visible". A window of rows t+a .. t+b is usable when every row in it exists, belongs to one
episode and has a visible ``y``: no window spans two episodes or touches a not-visible row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.shared.errors import IdentificationError

__all__ = ["Record", "check_record", "past_matrix", "stack_rows", "window_mask"]


@dataclass(frozen=True)
class Record:
    """A validated record of one object.

    Attributes:
        u: Inputs, shape (N, m), float64, finite.
        y: Outputs, shape (N, q), float64; rows all-NaN where not visible.
        episode: Episode ids, shape (N,), int64.
        visible: Shape (N,), True where the row of ``y`` is finite.
    """

    u: NDArray[np.float64]
    y: NDArray[np.float64]
    episode: NDArray[np.int64]
    visible: NDArray[np.bool_]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.u.shape[1]

    @property
    def q(self) -> int:
        """Number of outputs."""
        return self.y.shape[1]


def check_record(
    u: NDArray[np.floating], y: NDArray[np.floating], episode: NDArray[np.integer] | None = None
) -> Record:
    """Validate a record and return it as float64 arrays with a visibility mask.

    Args:
        u: Inputs, shape (N, m) (a 1-D array is taken as m = 1).
        y: Outputs, shape (N, q) (a 1-D array is taken as q = 1); NaN rows = not visible.
        episode: Optional episode ids, shape (N,).

    Returns:
        The validated :class:`Record`.

    Raises:
        IdentificationError: On mismatched lengths, wrong dimensions, non-finite inputs,
            infinite outputs, or rows of ``y`` that are only partly NaN.
    """
    u_arr = np.asarray(u, dtype=np.float64)
    y_arr = np.asarray(y, dtype=np.float64)
    if u_arr.ndim == 1:
        u_arr = u_arr[:, None]
    if y_arr.ndim == 1:
        y_arr = y_arr[:, None]
    if u_arr.ndim != 2 or y_arr.ndim != 2:
        raise IdentificationError(
            f"u and y: expected 2-D arrays (N, m) and (N, q), got shapes {u_arr.shape} and "
            f"{y_arr.shape}"
        )
    if u_arr.shape[0] != y_arr.shape[0]:
        raise IdentificationError(
            f"u and y: expected the same number of rows, got {u_arr.shape[0]} and "
            f"{y_arr.shape[0]}; pair each command u(t) with the features y(t) of the same step"
        )
    if u_arr.shape[1] == 0 or y_arr.shape[1] == 0:
        raise IdentificationError(
            f"u and y: expected at least one column each, got shapes {u_arr.shape}, {y_arr.shape}"
        )
    if not np.isfinite(u_arr).all():  # the row-wise checks only once a check fails
        bad_u = ~np.isfinite(u_arr).all(axis=1)
        raise IdentificationError(
            f"u: expected finite inputs, got NaN or inf in {int(bad_u.sum())} row(s), first at "
            f"row {int(np.argmax(bad_u))}; every step needs the command that was applied"
        )
    if np.isinf(y_arr).any():
        row = int(np.argmax(np.isinf(y_arr).any(axis=1)))
        raise IdentificationError(
            f"y: expected finite features or an all-NaN row for 'not visible', got inf at row {row}"
        )
    nan = np.isnan(y_arr)
    any_nan = nan.any(axis=1) if nan.any() else np.zeros(y_arr.shape[0], dtype=bool)
    partial = any_nan & ~nan.all(axis=1) if any_nan.any() else any_nan
    if partial.any():
        row = int(np.argmax(partial))
        raise IdentificationError(
            f"y: row {row} is partly NaN; a not-visible object must have every feature NaN "
            f"(mark the whole row), got {y_arr[row].tolist()}"
        )
    if episode is None:
        ep = np.zeros(u_arr.shape[0], dtype=np.int64)
    else:
        ep = np.asarray(episode)
        if ep.shape != (u_arr.shape[0],):
            raise IdentificationError(
                f"episode: expected shape ({u_arr.shape[0]},) like u's rows, got {ep.shape}"
            )
        if not np.issubdtype(ep.dtype, np.integer):
            raise IdentificationError(f"episode: expected integer ids, got dtype {ep.dtype}")
        ep = ep.astype(np.int64)
    return Record(u=u_arr, y=y_arr, episode=ep, visible=~any_nan)


def window_mask(record: Record, first: int, last: int) -> NDArray[np.bool_]:
    """Return the rows t whose window of rows t+first .. t+last is usable.

    Args:
        record: The validated record.
        first: Offset of the window's first row (e.g. -l for the past).
        last: Offset of the window's last row (e.g. k-1 for the future).

    Returns:
        Boolean mask of shape (N,).
    """
    n_rows = record.u.shape[0]
    breaks = np.ones(n_rows, dtype=bool)
    breaks[1:] = (record.episode[1:] != record.episode[:-1]) | ~record.visible[:-1]
    breaks |= ~record.visible
    segment = np.cumsum(breaks)
    segment[~record.visible] = -1
    mask = np.zeros(n_rows, dtype=bool)
    lo, hi = max(0, -first), min(n_rows, n_rows - last)
    if hi > lo:
        t = np.arange(lo, hi)
        start, end = segment[t + first], segment[t + last]
        mask[t] = (start == end) & (start >= 0)
    return mask


def stack_rows(x: NDArray[np.float64], rows: NDArray[np.intp], offsets: range) -> NDArray:
    """Stack ``x[rows + o]`` side by side for each offset o, shape (len(rows), len(offsets) * d)."""
    return np.concatenate([x[rows + o] for o in offsets], axis=1)


def past_matrix(record: Record, rows: NDArray[np.intp], l: int) -> NDArray[np.float64]:
    """Return the past vectors p(t) of the given rows, one per row, shape (len(rows), l(m+q)).

    p(t) = [u(t-1); ...; u(t-l); y(t-1); ...; y(t-l)] (Uchibe et al. 1998, §2.2).
    """
    lags = range(-1, -l - 1, -1)
    return np.concatenate([stack_rows(record.u, rows, lags), stack_rows(record.y, rows, lags)], 1)
