"""The largest lag a record supports, and why the next one is not.

A lag l needs enough windows for its canonical analysis and more rows with a full past
of l steps than its order regressions have regressors; held out or out of fold, every
fold's fitting data must meet both. :func:`~cvarl.offboard.identification.search.identify`
and :func:`~cvarl.offboard.identification.scan.scan_lags` search only the lags
:func:`supported_lag` returns, and say why the search stops there.
"""

from __future__ import annotations

from cvarl.offboard.identification.folds import fold_blocks
from cvarl.offboard.identification.lagfit import regression_rows, windows_needed
from cvarl.offboard.identification.windows import Record, window_mask

__all__ = ["lag_shortfall", "supported_lag"]


def lag_shortfall(record: Record, l: int, k: int, scoring: str) -> str | None:
    """Return why the data cannot support lag l (future horizon k), or None if it can.

    Lag l is supported when the canonical analysis has enough windows and the orders up
    to min(l(m+q), kq) have more scoring rows (full past of l steps) than regressors; out
    of fold, every fold's fit on the other blocks must too. Every condition only gets
    harder as l grows (for k = l or k fixed), so the supported lags are 1 .. l_top.
    """
    m, q = record.m, record.q
    n_max = min(l * (m + q), k * q)
    regressors = 1 + m + n_max + q
    need = windows_needed(record, l, k)
    fits = [("all rows", record, regression_rows(record, l).size)]
    if scoring != "in_sample":
        fits = [
            (f"rows {start}..{stop - 1} held out", rest, regression_rows(rest, l).size)
            for start, stop, rest, _ in fold_blocks(record, l)
        ]
    for what, data, n_scoring in fits:
        windows = int(window_mask(data, -l, k - 1).sum())
        if windows < need:
            return (
                f"l={l}, k={k} needs {need} usable windows of {l + k} consecutive visible rows "
                f"in one episode (one episode of {need + l + k - 1} rows), got {windows} "
                f"({what})"
            )
        if n_scoring <= regressors:
            return (
                f"l={l} scores orders up to {n_max} and needs more than {regressors} rows "
                f"with a full past of {l} steps, got {n_scoring} ({what})"
            )
    return None


def supported_lag(record: Record, l_max: int, k: int | None, scoring: str) -> tuple[int, str]:
    """Return the largest l <= l_max the data supports (0 if none) and why l + 1 is not.

    The reason is empty when l_max itself is supported.
    """
    for l in range(1, l_max + 1):
        shortfall = lag_shortfall(record, l, l if k is None else k, scoring)
        if shortfall is not None:
            return l - 1, shortfall
    return l_max, ""
